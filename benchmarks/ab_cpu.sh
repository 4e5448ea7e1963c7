#!/usr/bin/env bash
# CPU A/B of this checkout against BASE (a git revision, default HEAD~1), on this machine, runs
# alternating ROUNDS times (default 2): the tiny cup with breakage (state_hash.py: wall time and
# whether the final state is bitwise the same), bench_breaker.py at 2,197 grains in checks of 2
# cuts, and once each the CI cup (run_timed.py; curves.csv compared byte for byte).
#   BASE=2a8149b bash benchmarks/ab_cpu.sh
# Each tree is staged in /tmp/ab/{base,new} (the package with its kernels inside, as installed)
# and put first on PYTHONPATH, so the editable install is not used.
set -e
repo=$(pwd)
base=${BASE:-HEAD~1}
stage=/tmp/ab
rm -rf "$stage" && mkdir -p "$stage/src" "$stage/base" "$stage/new"
git archive "$base" warpdem kernels | tar -x -C "$stage/src"
cp -r "$stage/src/warpdem" "$stage/base/" && cp -r "$stage/src/kernels" "$stage/base/warpdem/kernels"
cp -r warpdem "$stage/new/" && cp -r kernels "$stage/new/warpdem/kernels"
echo "base $(git rev-parse --short "$base"), new $(git rev-parse --short HEAD)$(git diff --quiet || echo ' with changes')"
tiny=(examples/tiny_cup.toml --set 'grains.shape="irregular"' --set breakage.enabled=true --set breakage.sigma_lim0_MPa=5)
for round in $(seq "${ROUNDS:-2}"); do
  for tree in base new; do
    echo "tiny cup, $tree: $(PYTHONPATH=$stage/$tree python benchmarks/state_hash.py "${tiny[@]}" 2>/dev/null | tail -1)"
    echo "breaker, $tree: $(cd benchmarks && PYTHONPATH=$stage/$tree python bench_breaker.py --device cpu --sizes 2000 --fragments 500 --cuts 200 --per-check 2 2>/dev/null | tail -1)"
  done
done
for tree in base new; do
  PYTHONPATH=$stage/$tree python benchmarks/run_timed.py scenarios/cup_ci.toml --out "$stage/cup_ci_$tree" --device cpu --every 1000000 2>/dev/null \
    | tail -1 | cut -c1-200 | sed "s/^/CI cup, $tree: /"
done
cmp -s "$stage/cup_ci_base/curves.csv" "$stage/cup_ci_new/curves.csv" && echo "CI cup curves.csv: identical" || echo "CI cup curves.csv: differ"
