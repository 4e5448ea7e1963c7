"""The servo's approach in the CI cup (RESULTS, twenty-second session): the cup loaded to
20 MPa, then the servo asked for 10 MPa; the platen stress's 1000-step means. ``new``: the gain
as set_servo sets it (springs and dashpots, 7427f65); ``old``: the springs-only gain of before,
set by hand. Run from the repository root: python benchmarks/results/2026-12-18_servo_cup.py new"""
import sys, numpy as np, time
from warpdem.scenario import load_scenario
from warpdem.api import run_scenario
mode = sys.argv[1]
scenario = load_scenario("scenarios/cup_ci.toml")
result = run_scenario(scenario, device="cpu")
sim = result.simulation
sim.freeze(0, frozen=False)
sim.set_servo(0, 10e6, max_speed_m_s=0.2)
g = sim.model.platen_table.servo_gain.numpy()
if mode == "old":
    # the spring-only gain
    from warpdem.scene import PLATEN_WALL
    gr = sim.model.grain_rows
    import numpy as np
    in_world = gr.world == 0
    top = sim.data.pos.numpy()[: sim.model.n_grains, 2][in_world] + gr.bound_radius[in_world]
    touching = max(int(np.sum(top >= sim.platen_height()[0] - gr.bound_radius[in_world].max())), 1)
    kn = np.pi * np.median(gr.equiv_radius[in_world]) * sim.model.materials[0].pw_modulus_Pa
    g[0] = 0.5 * sim.model.containers[0].bottom_area_m2 / (kn * touching * sim.dt[0])
    sim.model.platen_table.servo_gain.assign(g)
print(mode, "gain", g[0], flush=True)
sim.report()
for k in range(15):
    sim.step(1000); rep = sim.report()
    v = sim.model.wall_table.velocity.numpy()[0, 1, 2]
    print(mode, (k+1)*1000, f"{rep.platen_stress_Pa[0]/1e6:.3f} MPa mean over 1000 steps, speed now {v:+.4f}", flush=True)
