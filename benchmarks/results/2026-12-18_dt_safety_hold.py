"""The tiny cup (examples/tiny_cup.toml) run to its target (3 MPa), then held with the platen
still for 5.8 ms of simulated time at time steps of F times the dt_safety 0.2 step, from the
same state: the stress it relaxes to shows where a dense packing's contacts stop being
resolved (twenty-fifth session, RESULTS.md:
"a time step that outruns its contacts").

    python benchmarks/results/2026-12-18_dt_safety_hold.py 1 2 2.5 3
"""
import sys

import numpy as np

import warpdem
from warpdem.simulation import stable_time_step

result = warpdem.run_scenario(warpdem.load_scenario("examples/tiny_cup.toml"), device="cpu")
sim = result.simulation
base = stable_time_step(sim.model, 0.2)[0]
state, height = sim.world_grain_state(0), sim.platen_height()[0]
for factor in [float(a) for a in sys.argv[1:]]:
    sim.set_world_grain_state(0, state)
    sim.freeze(0, False)
    sim.set_platen(0, height_m=height, velocity_m_s=0.0)
    sim.set_time_step(0, factor * base)
    sim.report()
    for _ in range(int(round(100 / factor))):
        sim.step(100)
        rep = sim.report()
    print(f"dt_safety {0.2 * factor:.2f}: stress after {100 * 100 * base * 1e3:.1f} ms held {rep.stress_Pa[0] / 1e6:.3f} MPa,"
          f" kinetic energy {rep.kinetic_energy_J[0]:.3e} J, finite {bool(np.isfinite(sim.positions()).all())}")
