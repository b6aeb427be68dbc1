#!/usr/bin/env bash
# Builds for aarch64 and tests the result under qemu user-mode emulation
# (docs/deploying.md, "Tests under emulation"). Timing under emulation means
# nothing; every check here is about correctness.
#
#   deploy/cross/test-emulated.sh [--build-only]
#
# 0. one release build for aarch64, in target/cross, of everything below
#    and of the package's binaries (deploy/debian/build.sh --target reuses
#    it); --build-only stops here, so that CI can build while it tests;
# 1. the unit tests of every crate and the integration tests that do not
#    measure time, emulated (the bridge's seqlock model test among them);
# 2. the lockstep experiment (controller/examples/one_trial.rs), emulated;
# 3. the same numbers on both architectures: bench offline's metrics.csv from
#    x86-64 and aarch64, 40 trials of the paper's law and 200 of the robust
#    one, compared cell by cell (worst relative difference at most 1e-12);
# 4. a short real-time run, plant and controller both emulated, talking over
#    iceoryx2, that must equal its offline replay to the last bit.
# Run deploy/cross/setup.sh first (as root); it is idempotent.
set -euo pipefail
cd "$(dirname "$0")/../.."
build_only=false
case "${1:-}" in
  --build-only) build_only=true ;;
  "") ;;
  *) echo "test-emulated.sh: unknown argument $1" >&2; exit 2 ;;
esac
T=aarch64-unknown-linux-gnu
# A build folder of its own: the host's (target/release) and this one never
# wait for each other's lock, so CI builds both at once and tests beside
# them. The host's proc macros and build scripts are compiled again for it.
D=${CROSS_TARGET_DIR:-target/cross}
mkdir -p "$D"
# Every cargo command below builds the same way.
# The arm64 package carries the bridge, so its crates (zenoh and its
# stack) build as the release profile says, like every other.
cross=(--release --locked --target "$T" --target-dir "$D")
# qemu's loader prefix, for the programs cargo runs and the children they
# start through binfmt_misc.
export QEMU_LD_PREFIX=${QEMU_LD_PREFIX:-/usr/$(cut -d- -f1 <<<"$T")-linux-gnu}
# No debug info in the cross build: the emulated tests need none, and the
# package strips it (deploy/debian/build.sh builds the same way, so it
# reuses this build).
export CARGO_PROFILE_RELEASE_DEBUG=false
out=target/emulated
rm -rf "$out" && mkdir -p "$out"
stage() { printf '\n== %s (%s)\n' "$1" "$(date -u +%H:%M:%S)"; }
seconds() { local s=$SECONDS; "$@"; echo "   took $((SECONDS - s)) s"; }

# The integration tests that run here, by binary and module; the others
# are in docs/deploying.md with the reason they are left to the native suite.
whole=(cycle_properties iceoryx2_hot_path_allocations seq_stamps_model)
modules=("controller:cli::" "controller:no_alloc::" "bench:config_errors::" "bench:fuzzed_inputs::")
test_args=("${cross[@]}" --workspace --lib --bins)
for t in "${whole[@]}"; do test_args+=(--test "$t"); done
# Unit tests that cannot hold under qemu-user, and why.
#   perf_event_open is not emulated (ENOSYS), so the system-call counter of
#   the hygiene meter cannot open its tracepoint; in CI the test requires it.
not_emulated=(thread_counters::tests::counts_exactly_the_calls_and_faults_between_snapshots)
skip_args=()
for t in "${not_emulated[@]}"; do skip_args+=(--skip "$t"); done

stage "cross-build for $T (release): binaries, tests, the example"
seconds cargo test "${test_args[@]}" --no-run
seconds cargo test "${cross[@]}" -p controller -p bench --test integration --no-run
seconds cargo build "${cross[@]}" --bins -p plant -p controller -p bench --example one_trial
$build_only && exit 0

stage "the unit tests of every crate and the emulated integration tests"
# Fewer generated cases than natively: emulation is about 20 times slower.
export CYCLE_PROPERTY_CASES=${CYCLE_PROPERTY_CASES:-300} FUZZ_INPUT_CASES=${FUZZ_INPUT_CASES:-200}
for t in "${not_emulated[@]}"; do echo "   NOT RUN under emulation: $t (see the reason in $0)"; done
start=$SECONDS
run_emulated() {
  if ! cargo test "$@" >>"$out/tests.log" 2>&1; then
    grep -E "panicked|FAILED|error" "$out/tests.log" | head -20
    echo "tests failed under emulation (the whole log: $out/tests.log)"
    exit 1
  fi
}
run_emulated "${test_args[@]}" -- "${skip_args[@]}"
for m in "${modules[@]}"; do
  run_emulated "${cross[@]}" -p "${m%%:*}" --test integration -- "${m#*:}"
done
awk '/^test result/ {p+=$4; f+=$6; i+=$8; n++} END {printf "   %d test binaries: %d passed, %d failed, %d ignored\n", n, p, f, i}' "$out/tests.log"
echo "   took $((SECONDS - start)) s"

stage "the lockstep experiment, emulated"
seconds "$D/$T/release/examples/one_trial"

stage "the same numbers on x86-64 and aarch64"
native=target/release/bench
[ -x "$native" ] || cargo build --release --locked -q -p bench
emulated=$D/$T/release/bench
offline() { # mode trials arch binary
  "$4" offline --trials "$2" --set controller.learning="$1" \
    --out "$out/offline-$1-$3" --no-plots >"$out/offline-$1-$3.log"
}
# The four runs at once, two emulated and two native: two cores stay busy.
start=$SECONDS
pids=()
for case in "paper 40" "robust 200"; do
  read -r mode trials <<<"$case"
  offline "$mode" "$trials" x86-64 "$native" & pids+=($!)
  offline "$mode" "$trials" aarch64 "$emulated" & pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
echo "   the four offline runs took $((SECONDS - start)) s"
for case in "paper 40" "robust 200"; do
  read -r mode trials <<<"$case"
  printf '   %s, %s trials: ' "$mode" "$trials"
  python3 deploy/cross/compare-metrics.py "$out/offline-$mode-x86-64/metrics.csv" \
    "$out/offline-$mode-aarch64/metrics.csv" --limit 1e-12
done

stage "a short real-time run, plant and controller emulated, over iceoryx2"
# A prefix of its own: CI runs this beside tests that run loops of theirs.
seconds "$emulated" run --trials 2 --set services.prefix="emulated-$$" --out "$out/run" \
  --no-plots | tail -n 4
python3 - "$out/run/report.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
exits = r["exit_codes"]
assert exits["plant"] == 0 and exits["controller"] == 0, f"exit codes {exits}"
plant = r["plant"]
assert plant["answered"] > 0, "no tick was answered"
rep = r["replay"]
assert rep and rep["identical"], f"the emulated run differs from its replay: {rep}"
print(f"   answered {plant['answered']} of {plant['trial_ticks']} ticks, missed {plant['missed']}; "
      f"replay identical over {rep['trials_compared']} trials")
PY
echo
echo "emulated tests passed"
