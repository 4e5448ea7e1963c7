import sys, numpy as np
sys.argv = ["state_hash.py", "examples/tiny_cup.toml", "--set", 'grains.shape="irregular"', "--set", "breakage.enabled=true", "--set", "breakage.sigma_lim0_MPa=5"]
import warpdem.breakage as b
orig = None
calls = {"cuts": 0}
def wrapped(v, n, off):
    h = np.sort(np.abs(v @ n - off)) / np.abs(v).max()
    r = orig(v, n, off)
    print("re-cut: nearest vertex heights (share of size)", h[:3], "shift", None if r is None else (r - off) / np.abs(v).max())
    return r

oex = b._split_exactly
def ex(solid, pieces):
    ok = oex(solid, pieces)
    if not ok: print("inexact split: relative error", (pieces[0].volume() + pieces[1].volume() - solid.volume()) / solid.volume())
    return ok
b._split_exactly = ex
ocut = b.cut
def c(*a, **k):
    calls["cuts"] += 1; return ocut(*a, **k)
b.cut = c
import runpy; runpy.run_path("benchmarks/state_hash.py", run_name="__main__")
print("cuts tried", calls["cuts"])
