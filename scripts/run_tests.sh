#!/usr/bin/env bash
# `make test`: every test, in two phases (extra arguments go to every pytest run):
#   1. the unit tests (no node processes, `-m "not topic"`) but those marked `untimed`, on
#      CONTARM_TEST_WORKERS processes (pytest-xdist; default: one per CPU, at most 4), each with one
#      math thread, and beside them the
#      topic-level tests marked `beside_units` (a pipeline whose outputs, not timings, are judged:
#      `report --fast`, collected first so that it starts first);
#   2. the other topic-level tests, one at a time: their nodes run in clock pace, and a test beside
#      them at the same priority would take the CPU their deadlines are judged on;
# and from the start beside both, at the lowest CPU priority (nice 19, one math thread), the tests
# marked `untimed` (nothing judged on time: topic-level tests of lockstep graphs, services and files;
# unit tests that train models), on the CPU the others leave idle (about half of the two cores here
# while the clock-paced tests run); their output follows the phases'.
# A phase that selects no test (pytest's exit code 5, e.g. a path with unit tests only) is not a failure
# unless neither selects one.
set -uo pipefail

cpus="$(nproc 2>/dev/null || echo 1)"
workers="${CONTARM_TEST_WORKERS:-$(( cpus < 4 ? cpus : 4 ))}"
if ! [[ "$workers" =~ ^[0-9]+$ ]]; then
  echo "run_tests: CONTARM_TEST_WORKERS must be a whole number, not '$workers'" >&2
  exit 2
fi

started=$SECONDS
untimed_log="$(mktemp "${TMPDIR:-/tmp}/contarm-untimed.XXXXXX")"
OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
  nice -n 19 python -m pytest -m "untimed and not beside_units" -p no:xdist "$@" > "$untimed_log" 2>&1 &
untimed_pid=$!
if (( workers > 1 )); then
  echo "== unit tests on $workers workers (the untimed tests beside them and the next phase, at nice 19) =="
  # one BLAS/torch thread per worker: $workers workers with a thread per core each would oversubscribe
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
    python -m pytest -m "(not topic or beside_units) and not untimed" -n "$workers" "$@"
else
  echo "== unit tests (the untimed tests beside them and the next phase, at nice 19) =="
  python -m pytest -m "(not topic or beside_units) and not untimed" -p no:xdist "$@"
fi
unit=$?
echo "== topic-level tests, one at a time =="
python -m pytest -m "topic and not untimed and not beside_units" -p no:xdist "$@"
topic=$?
wait "$untimed_pid"
untimed=$?
echo "== the untimed tests (run at nice 19 beside the phases above) =="
cat "$untimed_log"
rm -f "$untimed_log"
echo "run_tests: unit tests exit $unit, topic-level tests exit $topic, untimed tests exit $untimed," \
     "$(( SECONDS - started )) s in all"

ok() { [[ "$1" == 0 || "$1" == 5 ]]; }
if ok "$unit" && ok "$topic" && ok "$untimed"; then
  [[ "$unit" == 5 && "$topic" == 5 && "$untimed" == 5 ]] && exit 5
  exit 0
fi
for code in "$unit" "$topic" "$untimed"; do
  ok "$code" || exit "$code"
done
