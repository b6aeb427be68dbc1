# GitLab CI: the real-time gate, in its two modes (docs/ci-gate.md).
#
# Merge into .gitlab-ci.yml and keep the job that fits.
#
# `rt-gate-ab` (any runner, a new VM per job too): the merge request's
# target branch's merge base is built and run beside the candidate on the
# same runner, in the same job, and every figure is judged by the
# difference. Nothing measured on another machine is read.
#
# `rt-gate-stored` (a fixed runner, tagged `rt`): the gate reads this
# runner's own baseline from bench/baselines/, chosen by fingerprint
# (`bench ci --write-baseline` on the runner, then commit the file).
#
# Both: a shell executor (a container executor hides the host's scheduler
# and needs --privileged for SCHED_FIFO); the job runs as root, or its user
# has CAP_SYS_NICE and CAP_IPC_LOCK and perf rights for the system-call
# counter (kernel.perf_event_paranoid = -1, tracefs mounted); valgrind is
# installed (without it the gate exits 2); `concurrent = 1`, since two gates
# at once measure each other. On the fixed runner, pin gitlab-runner to the
# housekeeping core (CPUAffinity=0) or boot with isolcpus=1 and point
# rt.plant-cpu and rt.controller-cpu at the isolated core.
#
# Exit codes: 0 pass, 1 regression, 2 the gate could not judge.

rt-gate-ab:
  variables:
    GIT_DEPTH: "0" # the base commit must be in the clone
  cache:
    key: ci-ab
    paths:
      - target/ci-ab/ # base builds, keyed by commit id inside
  script:
    - cargo build --release --locked -p bench
    - BASE="${CI_MERGE_REQUEST_DIFF_BASE_SHA:-$CI_COMMIT_BEFORE_SHA}"
    - >
      target/release/bench ci --against "$BASE"
      --out target/ci-gate
      --junit target/ci-gate/junit.xml
      --summary-md target/ci-gate/summary.md
  artifacts:
    when: always
    reports:
      junit: target/ci-gate/junit.xml
    paths:
      - target/ci-gate/gate.json
      - target/ci-gate/summary.md
    expire_in: 30 days

rt-gate-stored:
  tags: [rt]
  variables:
    GIT_DEPTH: "0" # git describe needs the tags
  script:
    - cargo build --release --locked -p bench
    - >
      target/release/bench ci
      --out target/ci-gate
      --junit target/ci-gate/junit.xml
      --summary-md target/ci-gate/summary.md
  artifacts:
    when: always
    reports:
      junit: target/ci-gate/junit.xml
    paths:
      - target/ci-gate/
    expire_in: 30 days
