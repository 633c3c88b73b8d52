# Shared by the bench scripts: run_cells DIR CELL... runs each "NAME|flags" cell as
# `$CELL_COMMAND FLAGS --out DIR/NAME` (default `python dril.py`; log in DIR/NAME.log), two at a
# time (CELL_JOBS, default 2), one thread each (CELL_THREADS; CELL_JOBS=1 CELL_THREADS=2 runs one
# cell at a time on both cores).  Resumable: a cell whose results.json exists is skipped, and one
# with a checkpoint.pt (stopped by SIGTERM or Ctrl-C) continues from it with --resume, its log
# appended to.  Source it; do not run it.
run_cell() {
  name=${1%%|*}; flags=${1#*|}
  [ -f "$2/$name/results.json" ] && { echo "skip $name (done)"; return; }
  mkdir -p "$2/$(dirname "$name")"
  if [ -f "$2/$name/checkpoint.pt" ]; then
    echo "resume $name: ${CELL_COMMAND:-python dril.py} --resume $2/$name"
    OMP_NUM_THREADS=${CELL_THREADS:-1} ${CELL_COMMAND:-python dril.py} --resume "$2/$name" >> "$2/$name.log" 2>&1
  else
    echo "start $name: ${CELL_COMMAND:-python dril.py} $flags"
    OMP_NUM_THREADS=${CELL_THREADS:-1} ${CELL_COMMAND:-python dril.py} $flags --out "$2/$name" > "$2/$name.log" 2>&1
  fi \
    && echo "done $name: $(tail -4 "$2/$name.log" | tr -s ' ' | tr '\n' ' ')" \
    || if tail -n 1 "$2/$name.log" | grep -q "checkpoint saved: resume"; then
         echo "stopped $name at a checkpoint (run the same command again to continue it)"
       else
         echo "FAILED $name (see $2/$name.log)"
       fi
}
export -f run_cell
run_cells() {
  dir=$1; shift
  for var in CELL_JOBS CELL_THREADS; do
    [[ ${!var:-1} =~ ^[1-9][0-9]*$ ]] || { echo "$var: '${!var}' is not a count (expected a positive integer)" >&2; return 2; }
  done
  mkdir -p "$dir"
  printf '%s\n' "$@" | xargs -P "${CELL_JOBS:-2}" -I{} bash -c 'run_cell "$@"' _ {} "$dir"
}
