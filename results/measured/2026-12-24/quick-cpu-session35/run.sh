#!/bin/bash
# the quick preset cold on the CPU: session 34's last commit (627e72d, git archive into /tmp/old627), then this session's (e25ae40, into /tmp/new35), one after the other
for tree in old627 new35; do
  rm -rf /tmp/cache-$tree /tmp/out-$tree
  cd /tmp/$tree
  start=$(date +%s.%N)
  RND_DAGGER_JAX_CACHE=/tmp/cache-$tree PYTHONPATH=/tmp/$tree python -m experiments.benchmark --out /tmp/out-$tree > /tmp/log-$tree.txt 2>&1
  echo "$tree: command $(echo "$(date +%s.%N) - $start" | bc) s" >> /tmp/ab35.txt
done
