#!/usr/bin/env bash
# `make test` (after ruff): the suite in two parts, one after the other, so that no
# wall-clock test ever shares the machine with the rest of the suite.
#   1. The tests whose results do not depend on time (including PROCESS_MODULES, which
#      only wait for other processes) on two workers (pytest-xdist), a module's tests on
#      one worker in file order (--dist loadfile): several modules are a day at the
#      clinic in order, sharing one console or run (split across workers, each worker
#      made its own and a test found another's state missing).
#   2. The wall-clock tests (real-time loops, rates, latencies, a browser: conftest.py's
#      WALL_CLOCK_MODULES) alone, in one process at normal priority.
# The second part runs even when the first fails; both print as they go, and a summary
# of both follows. Fails when either part fails (or collects nothing).
set -uo pipefail
python="$1"
shift

started=$SECONDS
echo "---- 1/2: the tests whose results do not depend on time (2 workers) ----"
"$python" -m pytest -m "not wall_clock" -n 2 --dist loadfile "$@"
independent=$?
independent_s=$(( SECONDS - started ))

started=$SECONDS
echo "---- 2/2: the wall-clock tests, alone ----"
"$python" -m pytest -m wall_clock "$@"
wall=$?
wall_s=$(( SECONDS - started ))

verdict() { if [ "$1" -eq 0 ]; then echo "passed"; else echo "FAILED (pytest exit $1)"; fi; }
echo "---- make test: the time-independent tests $(verdict "$independent") in ${independent_s} s;" \
     "the wall-clock tests $(verdict "$wall") in ${wall_s} s ----"
exit $(( independent != 0 || wall != 0 ))
