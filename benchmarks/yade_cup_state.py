"""Yade side of benchmarks/peer_yade.py: time Yade's Polyhedra on a given cup packing.

Run by Yade's own interpreter:  yade -j1 -n -x benchmarks/yade_cup_state.py STATE.json STEPS DT
Prints one JSON line: grains, steps, seconds per step, Yade version, threads.
The packing (42-vertex icosphere grains as world-frame vertices, cylinder) comes from warpdem;
contact model: Yade's volumetric polyhedra law (Law2_PolyhedraGeom_PolyhedraPhys_Volumetric),
facet cylinder (48 segments), bottom and platen walls, gravity, Newton damping 0.3.
"""
import json
import math
import sys
import time

from yade import polyhedra_utils, geom, utils
from yade.wrapper import *  # noqa: F401,F403  (engines and materials)
from yade.minieigenHP import Vector3

state = json.load(open(sys.argv[1]))
steps = int(sys.argv[2])
dt = float(sys.argv[3])  # PWaveTimeStep knows no polyhedra; warpdem's undamped step at this stiffness
mat = PolyhedraMat(young=1e9, poisson=0.25, frictionAngle=math.atan(0.5), density=2650)
O.materials.append(mat)
radius, platen = state["cylinder_radius_m"], state["platen_height_m"]
O.bodies.append(geom.facetCylinder((0, 0, 0.5 * platen), radius, platen, segmentsNumber=48, wallMask=4, material=mat))
O.bodies.append(utils.wall((0, 0, 0), axis=2, sense=1, material=mat))
O.bodies.append(utils.wall((0, 0, platen), axis=2, sense=-1, material=mat))
for verts in state["vertices_m"]:
    # world-frame vertices: Yade finds the centroid and principal frame and places the body
    O.bodies.append(polyhedra_utils.polyhedra(mat, v=[Vector3(*v) for v in verts]))
O.engines = [
    ForceResetter(),
    InsertionSortCollider([Bo1_Polyhedra_Aabb(), Bo1_Wall_Aabb(), Bo1_Facet_Aabb()]),
    InteractionLoop(
        [Ig2_Wall_Polyhedra_PolyhedraGeom(), Ig2_Polyhedra_Polyhedra_PolyhedraGeom(), Ig2_Facet_Polyhedra_PolyhedraGeom()],
        [Ip2_PolyhedraMat_PolyhedraMat_PolyhedraPhys()],
        [Law2_PolyhedraGeom_PolyhedraPhys_Volumetric()],
    ),
    NewtonIntegrator(damping=0.3, gravity=(0, 0, -9.81)),
]
O.dt = dt
O.run(20, True)
t0 = time.perf_counter()
O.run(steps, True)
seconds = (time.perf_counter() - t0) / steps
print(json.dumps({"peer": "yade", "version": yade.config.version if hasattr(yade, "config") else "", "threads": O.numThreads,
                  "grains": len(state["vertices_m"]), "steps": steps, "seconds_per_step": seconds,
                  "interactions": len([i for i in O.interactions if i.isReal]), "dt_s": O.dt,
                  "max_speed_m_s": max(b.state.vel.norm() for b in O.bodies if isinstance(b.shape, Polyhedra))}))
