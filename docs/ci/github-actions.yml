# GitHub Actions: the real-time gate, in its two modes (docs/ci-gate.md).
#
# Copy to .github/workflows/rt-gate.yml and keep the job that fits.
#
# `ab` (any runner, hosted ones too): the pull request's base commit is
# built and run beside the candidate on the same runner, in the same job,
# and every figure is judged by the difference. Nothing measured on another
# machine is read, so a new runner VM per job is fine. The loop's threads
# need SCHED_FIFO and locked memory, and the system-call counter needs perf
# rights: the gate runs under sudo, which hosted Linux runners allow.
#
# `stored` (a fixed self-hosted runner, labelled `rt`): the gate reads this
# runner's own baseline from bench/baselines/, chosen by fingerprint. Write
# it once on the runner (`bench ci --write-baseline`), commit the file, and
# write it again after a kernel or CPU change. Set up the runner:
#   - run the runner service as root, or grant its user CAP_SYS_NICE and
#     CAP_IPC_LOCK, and perf rights (root, or kernel.perf_event_paranoid = -1,
#     with tracefs mounted);
#   - keep the runner's own processes off the real-time core: run the
#     service with CPUAffinity=0 (systemd) or boot with isolcpus=1, and
#     match rt.plant-cpu / rt.controller-cpu to the isolated core.
#
# Both need valgrind (the instruction-count gate; without it the gate exits
# 2, it never passes silently). Exit codes: 0 pass, 1 regression, 2 the gate
# could not judge (unknown or unbuildable base, damaged baseline, no
# valgrind, bad arguments). The JUnit file feeds the test report, the
# Markdown file the job summary.

name: rt-gate
on: [pull_request, push]

jobs:
  ab:
    runs-on: ubuntu-latest
    timeout-minutes: 40
    steps:
      - uses: actions/checkout@v4
        with:
          fetch-depth: 0 # the base commit must be in the clone
      - name: Tools
        run: sudo apt-get update && sudo apt-get install -y valgrind
      - name: Cache the base builds (target/ci-ab is keyed by commit id inside)
        uses: actions/cache@v4
        with:
          path: target/ci-ab
          key: ci-ab-${{ runner.os }}-${{ hashFiles('Cargo.lock') }}
      - name: Build
        run: cargo build --release --locked -p bench
      - name: Gate (A/B against the base)
        env:
          BASE: ${{ github.event.pull_request.base.sha || github.event.before }}
        run: >
          sudo --preserve-env=PATH,CARGO_HOME,RUSTUP_HOME
          target/release/bench ci --against "$BASE"
          --out target/ci-gate
          --junit target/ci-gate/junit.xml
          --summary-md target/ci-gate/summary.md
      - name: Job summary
        if: always()
        run: cat target/ci-gate/summary.md >> "$GITHUB_STEP_SUMMARY" || true
      - name: Keep the reports
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: ci-gate-ab-${{ github.sha }}
          path: |
            target/ci-gate/gate.json
            target/ci-gate/*.xml
            target/ci-gate/*.md

  stored:
    runs-on: [self-hosted, linux, rt]
    timeout-minutes: 20
    steps:
      - uses: actions/checkout@v4
        with:
          fetch-depth: 0 # git describe needs the tags
      - name: Build
        run: cargo build --release --locked -p bench
      - name: Gate (this runner's stored baseline)
        run: >
          target/release/bench ci
          --out target/ci-gate
          --junit target/ci-gate/junit.xml
          --summary-md target/ci-gate/summary.md
      - name: Job summary
        if: always()
        run: cat target/ci-gate/summary.md >> "$GITHUB_STEP_SUMMARY" || true
      - name: Keep the reports (bench trend reads them)
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: ci-gate-${{ github.sha }}
          path: |
            target/ci-gate/*.json
            target/ci-gate/*.xml
            target/ci-gate/*.md
            target/ci-gate/*.png
            target/ci-gate/attempt-*/report.json
