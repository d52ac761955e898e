#!/usr/bin/env bash
# `make test`: the wall-clock tests (real-time loops, latencies, a browser) in the
# foreground at normal priority; at the same time, in the background, the tests whose
# results do not depend on time, on one process at the lowest priority (nice 19), so
# they only take the CPU time the wall-clock tests leave idle (about 1.3 of this
# machine's 2 cores: the loops sleep between their periods). Fails if either part fails;
# the background part's output follows the foreground's.
set -uo pipefail
python="$1"
log="$(mktemp)"
nice -n 19 "$python" -m pytest -m "not wall_clock" -p no:cacheprovider > "$log" 2>&1 &
background=$!
"$python" -m pytest -m wall_clock
wall=$?
wait "$background"
independent=$?
echo "---- the tests whose results do not depend on time (run in the background) ----"
cat "$log"
rm -f "$log"
exit $(( wall != 0 || independent != 0 ))
