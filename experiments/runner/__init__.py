"""The benchmark's machinery: presets, grids, the grid runner, checkpoints, the CLI helpers, timers."""
