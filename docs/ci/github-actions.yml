# GitHub Actions: the real-time gate on a self-hosted runner.
#
# Copy to .github/workflows/rt-gate.yml. The hosted runners share cores and
# cannot give SCHED_FIFO, so the gate needs a self-hosted runner:
#   - register it with the label `rt` (Settings > Actions > Runners);
#   - run the runner service as root, or grant its user CAP_SYS_NICE and
#     CAP_IPC_LOCK (the loop's threads take SCHED_FIFO and lock memory) and
#     perf rights for the system-call counter (root, or
#     kernel.perf_event_paranoid = -1, with tracefs mounted);
#   - keep the runner's own processes off the real-time core: run the
#     service with CPUAffinity=0 (systemd) or boot with isolcpus=1, and
#     match rt.plant-cpu / rt.controller-cpu to the isolated core;
#   - install valgrind on the runner (the instruction-count gate needs it;
#     without it the gate exits 2, it never passes silently).
#
# Exit codes: 0 pass, 1 regression, 2 the gate could not judge (no baseline,
# no valgrind, bad arguments). The JUnit file feeds the test report, the
# Markdown file the job summary.

name: rt-gate
on: [pull_request, push]

jobs:
  gate:
    runs-on: [self-hosted, linux, rt]
    timeout-minutes: 20
    steps:
      - uses: actions/checkout@v4
        with:
          fetch-depth: 0 # git describe needs the tags
      - name: Build
        run: cargo build --release --locked -p bench
      - name: Gate
        run: >
          cargo run --release -p bench -- ci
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
