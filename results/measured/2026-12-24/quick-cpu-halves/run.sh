#!/bin/bash
# the quick preset cold on the CPU at 7f1ceaf: --finish inline (as before), then apart (the new default), one after the other
cd /tmp/ab36
for finish in inline apart; do
  rm -rf /tmp/cache36-$finish /tmp/out36-$finish
  start=$(date +%s.%N)
  RND_DAGGER_JAX_CACHE=/tmp/cache36-$finish PYTHONPATH=/tmp/ab36 python -m experiments.benchmark --finish $finish --out /tmp/out36-$finish > /tmp/log36-$finish.txt 2>&1
  echo "$finish: command $(echo "$(date +%s.%N) - $start" | bc) s" >> /tmp/ab36.txt
done
