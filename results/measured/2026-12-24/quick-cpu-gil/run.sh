#!/bin/bash
# old (session 33's end, 5c5f6d6) then new (HEAD), each cold: an empty cache, the quick preset on the CPU
cd /tmp/old && rm -rf /tmp/ab/cache-old && RND_DAGGER_JAX_CACHE=/tmp/ab/cache-old /usr/bin/time -v python -m experiments.benchmark --out /tmp/ab/quick-old > /tmp/ab/old.log 2>&1
cd /work/main && rm -rf /tmp/ab/cache-new && RND_DAGGER_JAX_CACHE=/tmp/ab/cache-new /usr/bin/time -v python -m experiments.benchmark --out /tmp/ab/quick-new > /tmp/ab/new.log 2>&1
echo finished > /tmp/ab/done
