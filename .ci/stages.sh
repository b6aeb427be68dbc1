# Sourced by .ci/run: timed stages, background jobs, the table of stages
# at exit, and Debian packages. Not executable on its own.

STAGES=()
CURRENT_STAGE=

# stage NAME COMMAND...: runs COMMAND as one timed stage.
stage() {
  local name=$1 start=$SECONDS
  shift
  CURRENT_STAGE=$name
  printf '\n== %s (%s)\n' "$name" "$(date -u +%H:%M:%S)"
  "$@"
  STAGES+=("$(printf '%6d s  %s' $((SECONDS - start)) "$name")")
  CURRENT_STAGE=
}

# background NAME LOG COMMAND...: starts COMMAND beside the stages that
# follow, at nice BACKGROUND_NICE (19, the lowest priority, unless set),
# its output to LOG; wait_background NAME ends it and times it as NAME.
# Several may run at once.
declare -A BACKGROUND_PID=() BACKGROUND_LOG=() BACKGROUND_START=()
background() {
  local name=$1 log=$2 nice=${BACKGROUND_NICE:-19}
  shift 2
  BACKGROUND_LOG[$name]=$log BACKGROUND_START[$name]=$SECONDS
  printf '\n== %s: started in the background (%s), log %s\n' "$name" \
    "$(date -u +%H:%M:%S)" "$log"
  # A session of its own, so that the table's trap can end it whole. A new
  # session is a new scheduling autogroup, which competes with the others
  # as an equal whatever its tasks' nice value: the group itself gets the
  # nice value (sched(7), "The autogroup feature").
  setsid bash -c 'echo "$0" >/proc/self/autogroup 2>/dev/null || true; exec nice -n "$0" "$@"' \
    "$nice" "$@" >"$log" 2>&1 &
  BACKGROUND_PID[$name]=$!
}
wait_background() {
  local name=$1 status=0
  wait "${BACKGROUND_PID[$name]}" || status=$?
  STAGES+=("$(printf '%6d s  %s (in the background)' $((SECONDS - BACKGROUND_START[$name])) "$name")")
  unset "BACKGROUND_PID[$name]"
  if [ "$status" != 0 ]; then
    tail -n 40 "${BACKGROUND_LOG[$name]}"
    echo "FAIL: $name exited $status (the whole log: ${BACKGROUND_LOG[$name]})"
    return "$status"
  fi
  grep -E "took|==" "${BACKGROUND_LOG[$name]}" || true
}

# The table of stages, printed when .ci/run exits for any reason.
stage_table() {
  local status=$?
  local pid
  for pid in "${BACKGROUND_PID[@]}"; do kill -- "-$pid" 2>/dev/null || true; done
  printf '\n== stages\n'
  local row
  for row in "${STAGES[@]}"; do echo "$row"; done
  [ -z "$CURRENT_STAGE" ] || printf '%8s  %s\n' FAILED "$CURRENT_STAGE"
  printf '%6d s  total (exit %d)\n' "$SECONDS" "$status"
  exit "$status"
}
trap stage_table EXIT
# A signal ends the run as a failure, and the table says so.
trap 'exit 143' TERM
trap 'exit 130' INT

# apt_install PACKAGE...: Debian packages, the index updated once per run.
APT_UPDATED=
apt_install() {
  [ -n "$APT_UPDATED" ] || { apt-get update -qq && APT_UPDATED=1; }
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}
