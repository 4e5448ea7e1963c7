#!/usr/bin/env bash
# One card session's measurements for the GPU performance issue, planned to fit its 30 minutes:
# the branches kept as patches in results/ are measured beside main on one card.
#
# Here, before asking for a card:
#   bash benchmarks/card_session.sh prepare
# writes (git-ignored) .whl/p0-p2 (the Warp wheel in three parts, DESIGN.md section 7) and the
# checkouts .frozen_clusters and .frozen_wall: each branch's patch (results/*.patch) applied to
# the commit it was made against, then merged with HEAD, package, kernels, scenarios and
# benchmarks only. Then the device calls, one after another (the machine stays warm 30 s), in
# the order of what matters most should the session's device time run out; each job fits one
# command's 600 s:
#   1. carry [.whl/p0, .frozen_clusters, .frozen_wall]: mkdir -p /tmp/wp && cp .whl/p0/* /tmp/wp/
#   2. carry [.whl/p1]:                                  cp .whl/p1/* /tmp/wp/
#   3. carry [.whl/p2]: bash .whl/p2/install.sh && export PYTHONPATH=/tmp/site && bash benchmarks/card_session.sh cup
#   4. (same machine)   export PYTHONPATH=/tmp/site && bash benchmarks/card_session.sh groups
#   5. (same machine)   export PYTHONPATH=/tmp/site && bash benchmarks/card_session.sh profiles
#   6. (same machine)   export PYTHONPATH=/tmp/site && bash benchmarks/card_session.sh wall_and_tests
# (the carried checkouts stay on the machine from call 1). Each job writes its log and a tarball
# of its run directories to $OUT and prints the log's summary lines.
#
# cup: the tiny cup with breakage for at most 60 s, to compile the kernels (gpu_groups.sh warmup);
#   then the paper's cup to 40 MPa with breakage, overlapped, on main with partial density scaling
#   to PARTIAL_DT s (default 3e-7: the fragments do not hold the time step below half the unbroken
#   packing's 6.5e-7 s; at 4.5e-7 and 6e-7 the paper's cup breaks more, "Partial density scaling
#   with the mass and the moments apart" in RESULTS), then to PARTIAL_DT2 s where that is set,
#   then without it, then on the clusters branch where CLUSTERS_CUP=true
#   (each stopped at WALL s if it has not reached 40 MPa, default 180); the scaled run's snapshots
#   kept (its 25 MPa one is what the profiles read). The scaled run goes first: it is the one
#   that may meet the target, should the call be cut short.
# groups: groups A and B as ten worlds of one state, overlapped, on main with partial density
#   scaling as the cup's first run (GROUPS_WALL s, default 300).
# profiles: the scaled cup's 25 MPa packing profiled kernel by kernel on main and the clusters branch, in
#   one world (1 and 8 threads a pair) and copied into ten worlds (groups A and B's size; 1, 2
#   and 4 threads a pair), float32 as CUDA runs by default, the neighbour list rebuilt from the
#   hash grid and from each world's rows (the default on CUDA up to 8,192 rows a world); one
#   rebuild timed each way (bench_rebuild.py).
# wall_and_tests: the wall-contacts branch profiled beside main in one world; main's CUDA tests, then the
#   clusters branch's (its cluster tests among them).
set -uo pipefail
repo=$(pwd)
export PYTHONUNBUFFERED=1
patches=("point_clusters:13025d3:.frozen_clusters" "wall_contacts:71b0fd5:.frozen_wall")
snapshot=/tmp/cup_paper_25MPa.h5  # written by the cup job, read by the later ones
summary() { grep -E "^== |^code: |^[0-9]+ steps of|^\{|passed|Error|error" "$1" | cut -c1-600; }

case ${1:-} in
  prepare)
    [ -d .whl/p2 ] || bash ../shared/tools/warp-wheel-parts.sh 1.19.0
    grep -qx '/.frozen\*/' .git/info/exclude 2>/dev/null || echo '/.frozen*/' >> .git/info/exclude
    for entry in "${patches[@]}"; do
      IFS=: read -r name base dir <<< "$entry"
      tmp=$(mktemp -d)
      git worktree add -q --detach "$tmp" "$base"
      (cd "$tmp" && git apply --index "$repo/benchmarks/results/2026-12-17_$name.patch" \
        && git -c user.name=card -c user.email=card@localhost commit -qm "$name" \
        && git -c user.name=card -c user.email=card@localhost merge -q --no-edit "$(git -C "$repo" rev-parse HEAD)") \
        || { echo "$name: the patch no longer applies or merges; refresh it" >&2; git worktree remove --force "$tmp"; exit 1; }
      rm -rf "$dir" && mkdir -p "$dir"
      git -C "$tmp" archive HEAD warpdem kernels benchmarks scenarios tests | tar -x -C "$dir"
      rm -rf "$dir/benchmarks/results"
      git worktree remove --force "$tmp"
      echo "$dir: $name on $base, merged with $(git rev-parse --short HEAD)"
    done ;;
  cup)
    log=$OUT/cup.log
    {
      date -u; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
      echo "== warm-up (compiling), partial density scaling to ${PARTIAL_DT:-3e-7} s"
      OUT=/tmp/runs/warmup OVERLAP=true PARTIAL_DT=${PARTIAL_DT:-3e-7} bash benchmarks/gpu_groups.sh warmup
      echo "== cup_paper main, partial density scaling to ${PARTIAL_DT:-3e-7} s"
      OUT=/tmp/runs/partial OVERLAP=true SNAPSHOTS=true PARTIAL_DT=${PARTIAL_DT:-3e-7} WALL=${WALL:-180} bash benchmarks/gpu_groups.sh cup_paper
      if [ -n "${PARTIAL_DT2:-}" ]; then
        echo "== cup_paper main, partial density scaling to $PARTIAL_DT2 s"
        OUT=/tmp/runs/partial2 OVERLAP=true PARTIAL_DT=$PARTIAL_DT2 WALL=${WALL:-180} bash benchmarks/gpu_groups.sh cup_paper
      fi
      echo "== cup_paper main"
      OUT=/tmp/runs/main OVERLAP=true WALL=${WALL:-180} bash benchmarks/gpu_groups.sh cup_paper
      if [ "${CLUSTERS_CUP:-false}" = true ]; then
        echo "== cup_paper clusters"
        (cd .frozen_clusters && OUT=/tmp/runs/clusters OVERLAP=true SNAPSHOTS=true WALL=${WALL:-180} bash ../benchmarks/gpu_groups.sh cup_paper)
      fi
      snaps=(/tmp/runs/partial/cup_paper/snapshots/step_*.h5)
      # the sixth level (0.1, 5, 10, 15, 20, 25 MPa), or the last one reached
      profiled=${snaps[5]:-${snaps[-1]}}
      cp "$profiled" "$snapshot" && echo "profiled later: $profiled"
      date -u
    } > "$log" 2>&1
    (cd /tmp/runs && tar czf "$OUT/cup_runs.tgz" --exclude=snapshots warmup partial $([ -d partial2 ] && echo partial2) main $([ -d clusters ] && echo clusters))
    cp "$snapshot" "$OUT/"
    summary "$log" ;;
  groups)
    log=$OUT/groups.log
    {
      date -u; echo "== groups_AB main, partial density scaling to ${PARTIAL_DT:-3e-7} s"
      OUT=/tmp/runs/groups OVERLAP=true PARTIAL_DT=${PARTIAL_DT:-3e-7} WALL=${GROUPS_WALL:-300} bash benchmarks/gpu_groups.sh groups_AB
      date -u
    } > "$log" 2>&1
    (cd /tmp/runs && tar czf "$OUT/groups_run.tgz" groups)
    summary "$log" ;;
  profiles)
    log=$OUT/profiles.log
    {
      date -u
      for worlds in "1 8" "10 1 2 4"; do
        set -- $worlds; n=$1; shift
        echo "== profile, $n world(s), threads a pair $*, the neighbour list from the grid and from each world's rows: main, then clusters"
        SNAPSHOT=$snapshot BEFORE="$repo/.frozen_clusters" PROFILE_ARGS="--narrow-phase-precision float32 --worlds $n --pair-parts $* --neighbour-search grid all_pairs --steps 20" \
          timeout $((n == 1 ? 150 : 260)) bash benchmarks/gpu_groups.sh profile_snapshot
      done
      echo "== rebuild, 1 and 10 worlds: main"
      SNAPSHOT=$snapshot timeout 60 bash benchmarks/gpu_groups.sh rebuild
      date -u
    } > "$log" 2>&1
    summary "$log" ;;
  wall_and_tests)
    log=$OUT/wall_and_tests.log
    {
      date -u; echo "== profile, 1 world: main, then wall-contacts"
      SNAPSHOT=$snapshot BEFORE="$repo/.frozen_wall" PROFILE_ARGS="--narrow-phase-precision float32 --pair-parts 1 8 --steps 20" \
        timeout 150 bash benchmarks/gpu_groups.sh profile_snapshot
      echo "== cuda_tests main"; timeout 200 bash benchmarks/gpu_groups.sh cuda_tests
      echo "== cuda_tests clusters"; (cd .frozen_clusters && timeout 250 bash benchmarks/gpu_groups.sh cuda_tests)
      date -u
    } > "$log" 2>&1
    summary "$log" ;;
  *) echo "usage: bash benchmarks/card_session.sh prepare|cup|groups|profiles|wall_and_tests (see the top of this file)" >&2; exit 2 ;;
esac
