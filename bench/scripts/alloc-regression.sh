#!/usr/bin/env bash
# A commit that allocates once per controller tick: the regression the A/B
# gate must fail (bench/tests/integration/ci_gate.rs,
# ab_gate_fails_a_commit_that_allocates_...). Clones this repository at HEAD
# into DIR, adds one heap allocation at the top of the law's compute, and
# commits it with a fixed author, committer and date (HEAD's), so that its id
# depends on HEAD alone: .ci/ab-builds builds it beside tier 1, and the
# test then finds it in the A/B cache.
#
#   bench/scripts/alloc-regression.sh DIR      prints the commit's id
set -euo pipefail
dir=${1:?usage: alloc-regression.sh DIR}
repo=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
rm -rf "$dir"
git clone --quiet --shared "$repo" "$dir"
signature='pub fn compute(&mut self, n: usize, q: &[f64; N], qd: &[f64; N]) -> LawOutput<N> {'
law=$(git -C "$dir" grep -l -F "$signature" -- '*.rs' ':!*/tests/*' | head -n 1 || true)
if [ -z "$law" ]; then
  echo "alloc-regression.sh: no source file outside the tests holds: $signature" >&2
  exit 1
fi
awk -v sig="$signature" '{ print } index($0, sig) {
  print "        std::hint::black_box(Vec::<f64>::with_capacity(4));" }' \
  "$dir/$law" >"$dir/$law.new"
mv "$dir/$law.new" "$dir/$law"
when=$(git -C "$dir" log -1 --format=%cI)
git -C "$dir" add -A
GIT_AUTHOR_DATE=$when GIT_COMMITTER_DATE=$when git -C "$dir" \
  -c user.name=test -c user.email=test@example.invalid \
  commit -q -m "One allocation per controller tick (a regression)"
git -C "$dir" rev-parse HEAD
