# Sourced by .ci/run: timed stages, the table of stages at exit, and the
# tools CI installs. Not executable on its own.

STAGES=()
CURRENT_STAGE=
CI_CACHE=${XDG_CACHE_HOME:-$HOME/.cache}/puma-ilc-ci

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
# follow, its output to LOG; wait_background ends it and times it as NAME.
BACKGROUND_PID= BACKGROUND_NAME= BACKGROUND_LOG= BACKGROUND_START=
background() {
  BACKGROUND_NAME=$1 BACKGROUND_LOG=$2 BACKGROUND_START=$SECONDS
  shift 2
  printf '\n== %s: started in the background (%s), log %s\n' "$BACKGROUND_NAME" \
    "$(date -u +%H:%M:%S)" "$BACKGROUND_LOG"
  # A session of its own, so that the table's trap can end it whole.
  setsid "$@" >"$BACKGROUND_LOG" 2>&1 &
  BACKGROUND_PID=$!
}
wait_background() {
  local status=0
  wait "$BACKGROUND_PID" || status=$?
  STAGES+=("$(printf '%6d s  %s (in the background)' $((SECONDS - BACKGROUND_START)) "$BACKGROUND_NAME")")
  BACKGROUND_PID=
  if [ "$status" != 0 ]; then
    tail -n 40 "$BACKGROUND_LOG"
    echo "FAIL: $BACKGROUND_NAME exited $status (the whole log: $BACKGROUND_LOG)"
    return "$status"
  fi
  grep -E "took|==" "$BACKGROUND_LOG" || true
}

# The table of stages, printed when .ci/run exits for any reason.
stage_table() {
  local status=$?
  [ -z "$BACKGROUND_PID" ] || kill -- "-$BACKGROUND_PID" 2>/dev/null || true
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

# cargo_tool NAME VERSION: a `cargo install`ed tool at that version. It is
# built once per machine into cargo's own bin folder, outside the clone,
# from a build folder that stays in CI_CACHE, and reused by later runs.
cargo_tool() {
  local name=$1 version=$2 have
  have=$("$name" --version 2>/dev/null | awk '{print $2}' || true)
  if [ "$have" = "$version" ]; then
    echo "$name $version: installed"
    return
  fi
  echo "$name $version: building (had: ${have:-none})"
  cargo install "$name" --locked --version "$version" --quiet \
    --target-dir "$CI_CACHE/cargo-install"
}
