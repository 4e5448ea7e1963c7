"""How many of the tiny cup's cuts split inexactly (pieces' volumes not adding up to the grain's
to breakage.VOLUME_CONSERVED): the state-hash run with every split checked.

    python benchmarks/results/2026-12-18_inexact_cuts_tiny_cup.py

At f60152f's parent (manifold3d's default precision, where the check did not exist) the same
wrapper around a copy of its ``cut`` found 5 of 318 cuts off by 1e-9 to 3e-8; at f60152f, none.
"""
import runpy
import sys

import warpdem.breakage as breakage

sys.argv = ["state_hash.py", "examples/tiny_cup.toml", "--set", 'grains.shape="irregular"', "--set", "breakage.enabled=true",
            "--set", "breakage.sigma_lim0_MPa=5"]
checked = {"splits": 0, "inexact": 0}
exact = breakage._split_exactly


def counted(solid, pieces):
    checked["splits"] += 1
    if not exact(solid, pieces):
        checked["inexact"] += 1
        print("inexact split: relative error", (pieces[0].volume() + pieces[1].volume() - solid.volume()) / solid.volume())
        return False
    return True


breakage._split_exactly = counted
runpy.run_path("benchmarks/state_hash.py", run_name="__main__")
print(checked)
