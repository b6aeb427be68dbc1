# GitHub Actions: the nightly property run (docs/tests.md, "Bad peers, bad
# files, another user"). Copy to .github/workflows/nightly-properties.yml.
#
# Each cycle machine against 1 000 000 random sequences of 500 events (100
# times what `cargo test` runs), and every damaged-file property with 100
# times its cases. A failure prints the event at which an invariant broke
# and the shrunk input; the regressions file is kept as an artifact, to be
# committed beside the test with a named regression test.

name: nightly-properties
on:
  schedule:
    - cron: "17 2 * * *"
  workflow_dispatch:

jobs:
  properties:
    runs-on: ubuntu-latest
    timeout-minutes: 240
    steps:
      - uses: actions/checkout@v4
      - name: The cycles against any peer
        env:
          CYCLE_PROPERTY_CASES: "1000000"
        run: cargo test --release --locked -p loop-core --test cycle_properties
      - name: Damaged files
        env:
          FUZZ_INPUT_CASES: "100000"
        run: cargo test --release --locked -p bench --test integration fuzzed_inputs::
      - name: Keep what failed
        if: failure()
        uses: actions/upload-artifact@v4
        with:
          name: proptest-regressions
          path: "**/*.proptest-regressions"
