"""Environments and their oracle experts, each usable without the library."""
