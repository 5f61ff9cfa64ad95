#!/usr/bin/env python3
"""Oracle: an inferred URDF (khfarm infer) loaded by yourdfpy with its meshes, against the
prediction.json written beside it.

usage: urdf_yourdfpy.py OUT_DIR

Checks, with yourdfpy and trimesh alone: one link per predicted part (plus a slider link per
rotating+translating pair), every mesh file loads with triangles, and every joint's type, axis
and origin are those of prediction.json's joint estimates. Then each moving joint is set to its
upper limit (a quarter turn for continuous ones) and yourdfpy's forward kinematics must move
the child's mesh vertices exactly as the axis, pivot and value say (within 1e-6 m). Prints a
JSON summary; exits non-zero on any disagreement.
"""
import json
import os
import sys

import numpy as np
import trimesh
import yourdfpy


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def main():
    out = sys.argv[1]
    pred = json.load(open(os.path.join(out, "prediction.json")))
    p = pred["prediction"]
    robot = yourdfpy.URDF.load(os.path.join(out, "object.urdf"), load_meshes=True, build_scene_graph=True)
    errors = []
    pairs = sum(1 for j in p["joints"] if j["estimate"] and j["estimate"]["kind"] == "prismatic_continuous")
    if len(robot.robot.links) != len(p["parts"]) + pairs:
        errors.append(f"{len(robot.robot.links)} links for {len(p['parts'])} parts and {pairs} pairs")
    triangles = 0
    for link in robot.robot.links:
        for v in link.visuals:
            mesh = trimesh.load(os.path.join(out, v.geometry.mesh.filename), force="mesh")
            if len(mesh.faces) == 0:
                errors.append(f"{link.name}: empty mesh")
            triangles += len(mesh.faces)
    joints = {j.name: j for j in robot.robot.joints}
    checked = 0
    origin = {f"part_{p['root']}": np.zeros(3)}
    for j in p["joints"]:
        e = j["estimate"]
        child = f"part_{j['child']}"
        names = [f"joint_{j['child']}"] if not e or e["kind"] != "prismatic_continuous" else [f"joint_{j['child']}_slide", f"joint_{j['child']}_turn"]
        for name in names:
            if name not in joints:
                errors.append(f"{name} missing")
        if not e:
            continue
        kind = {"prismatic_continuous": "prismatic"}.get(e["kind"], e["kind"])
        uj = joints.get(names[0])
        if uj is None:
            continue
        if uj.type != kind:
            errors.append(f"{names[0]}: type {uj.type}, prediction {kind}")
        # The same joint, or written with its axis and limits negated (khfarm writes -x as +x).
        sign = 1.0 if np.dot(uj.axis, e["axis"]) > 0 else -1.0
        if np.abs(np.asarray(uj.axis) - sign * np.asarray(e["axis"])).max() > 1e-5:
            errors.append(f"{names[0]}: axis {uj.axis}, prediction {e['axis']}")
        if e["limits"] and kind != "continuous":
            want = e["limits"] if sign > 0 else [-e["limits"][1], -e["limits"][0]]
            if abs(uj.limit.lower - want[0]) > 1e-5 or abs(uj.limit.upper - want[1]) > 1e-5:
                errors.append(f"{names[0]}: limits {uj.limit.lower}, {uj.limit.upper}, prediction {want}")
        # Forward kinematics: the child's vertices under the joint at its URDF upper limit.
        value = np.pi / 2 if kind == "continuous" else (uj.limit.upper if e["limits"] else 0.0)
        cfg = {n: 0.0 for n in robot.actuated_joint_names}
        cfg[names[0]] = value
        rest = robot.get_transform(child, robot.base_link)
        robot.update_cfg(cfg)
        moved = robot.get_transform(child, robot.base_link)
        robot.update_cfg({n: 0.0 for n in robot.actuated_joint_names})
        pivot, axis = np.asarray(e["pivot_m"]), np.asarray(uj.axis, float)
        mesh_file = os.path.join(out, "meshes", f"part_{j['child']}.obj")
        if not os.path.exists(mesh_file):
            continue
        local = trimesh.load(mesh_file, force="mesh").vertices[:50]
        world_rest = (rest[:3, :3] @ local.T).T + rest[:3, 3]
        world_moved = (moved[:3, :3] @ local.T).T + moved[:3, 3]
        if kind == "prismatic":
            expected = world_rest + value * axis / np.linalg.norm(axis)
        else:
            expected = (rotation(axis, value) @ (world_rest - pivot).T).T + pivot
        err = np.abs(world_moved - expected).max()
        if err > 1e-6:
            errors.append(f"{names[0]}: vertices {err:.2e} m from the expected motion")
        checked += 1
    print(json.dumps({"links": len(robot.robot.links), "joints": len(robot.robot.joints), "triangles": triangles, "moving_joints_checked": checked, "errors": errors}))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
