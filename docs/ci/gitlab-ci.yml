# GitLab CI: the real-time gate on a self-hosted runner.
#
# Merge into .gitlab-ci.yml. Use a shell executor (a container executor
# hides the host's scheduler and needs --privileged for SCHED_FIFO):
#   - register the runner with the tag `rt`;
#   - the gitlab-runner service runs as root, or its user has CAP_SYS_NICE
#     and CAP_IPC_LOCK, and perf rights for the system-call counter (root,
#     or kernel.perf_event_paranoid = -1, with tracefs mounted);
#   - pin gitlab-runner itself to the housekeeping core (systemd:
#     CPUAffinity=0) or boot with isolcpus=1, and point rt.plant-cpu and
#     rt.controller-cpu at the isolated core;
#   - concurrent = 1 in config.toml: two gates at once measure each other;
#   - install valgrind (without it the gate exits 2).
#
# Exit codes: 0 pass, 1 regression, 2 the gate could not judge.

rt-gate:
  tags: [rt]
  variables:
    GIT_DEPTH: "0" # git describe needs the tags
  script:
    - cargo build --release --locked -p bench
    - >
      cargo run --release -p bench -- ci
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
