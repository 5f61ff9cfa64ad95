#!/usr/bin/env python3
"""Oracle: khfarm's clean samples against yourdfpy + trimesh, read with the public MCAP readers.

usage: cloud_trimesh.py DATASET INPUT_ROOT [--per-object N] [--points N]

For up to N samples per object: yourdfpy loads the object's URDF with its meshes and poses it
at the sample's joint values. Then
- every checked point lies on the posed surface of its own part (trimesh closest point, 1e-4 m);
- each part holds the per-part floor plus its area share of the rest (binomial, 5 sigma);
- /tf composed from the root equals yourdfpy's world_from_link (1e-5);
- every point's motion label is its part's motion, and tree edges lie in the graph edges' list
  or are counted as violations.
"""
import argparse
import os
import sys

import numpy as np
import trimesh
import yourdfpy

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "examples"))
from read_shards import iter_samples  # noqa: E402  (the public-library reader we ship)


def quat_to_matrix(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def world_from_links(tf, root):
    parent_from = {}
    for t in tf.transforms:
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(t.rotation)
        m[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
        parent_from[t.child_frame_id] = (t.parent_frame_id, m)
    out = {root: np.eye(4)}

    def resolve(link):
        if link not in out:
            parent, m = parent_from[link]
            out[link] = resolve(parent) @ m
        return out[link]

    for link in parent_from:
        resolve(link)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("input_root")
    ap.add_argument("--per-object", type=int, default=2)
    ap.add_argument("--points", type=int, default=1500)
    args = ap.parse_args()
    import json
    manifest = json.load(open(os.path.join(args.dataset, "manifest.json")))
    rng = np.random.default_rng(0)
    seen = {}
    robots = {}
    checked = 0
    worst_dist = worst_tf = 0.0
    for shard in manifest["shards"]:
        for _, cloud, kin, tf in iter_samples(os.path.join(args.dataset, shard["path"])):
            oid = kin["object_id"]
            if seen.get(oid, 0) >= args.per_object:
                continue
            seen[oid] = seen.get(oid, 0) + 1
            urdf = os.path.join(args.input_root, kin["source"].split("/", 1)[1])
            if urdf not in robots:
                robot = yourdfpy.URDF.load(urdf, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False)
                for j in robot.robot.joints:  # khfarm normalises axes, as KDL and SAPIEN do
                    if j.axis is not None and np.linalg.norm(j.axis) > 0:
                        j.axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
                robots[urdf] = robot
            robot = robots[urdf]
            robot.update_cfg({k: v for k, v in kin["joint_values"].items() if k in robot.actuated_joint_names})
            scene = robot.scene
            parents = scene.graph.transforms.parents
            link_part = {link: p["id"] for p in kin["parts"] for link in p["links"]}
            meshes = {}
            for node in scene.graph.nodes_geometry:
                T, g = scene.graph[node]
                link = parents[node]
                part = link_part.get(link)
                m = scene.geometry[g].copy()
                m.apply_transform(T)
                meshes.setdefault(part, []).append(m)
            posed = {p: trimesh.util.concatenate(ms) for p, ms in meshes.items()}
            xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float64)
            inst = cloud["instance"].astype(int)
            n = len(xyz)
            # Each part with surface gets `floor` points, the rest are spread by area.
            total_area = sum(m.area for m in posed.values())
            floor = kin["min_part_points"]
            rest = n - floor * sum(m.area > 0 for m in posed.values())
            for p, m in posed.items():
                share = m.area / total_area
                got = np.count_nonzero(inst == p)
                if got < floor:
                    sys.exit(f"{oid} pose {kin['pose_index']}: part {p} holds {got} points, under the floor of {floor}")
                sigma = np.sqrt(max(share * (1 - share), 1e-12) * rest)
                if abs(got - floor - share * rest) > 5 * sigma + 1e-3 * n:
                    sys.exit(f"{oid} pose {kin['pose_index']}: part {p} holds {got - floor} of {rest} area-weighted points for {share:.4f} of the area")
            pick = rng.choice(n, size=min(args.points, n), replace=False)
            for p in np.unique(inst[pick]):
                idx = pick[inst[pick] == p]
                _, dist, _ = trimesh.proximity.closest_point(posed[int(p)], xyz[idx])
                worst_dist = max(worst_dist, float(dist.max()))
            root = robot.base_link
            ours = world_from_links(tf, root)
            for link, m in ours.items():
                theirs = robot.get_transform(frame_to=link, frame_from=root)
                worst_tf = max(worst_tf, float(np.abs(m - theirs).max()))
            motion_of = {p["id"]: p["motion"] for p in kin["parts"]}
            if not all(motion_of[int(i)] == int(mo) for i, mo in zip(inst[pick], cloud["motion"][pick])):
                sys.exit(f"{oid}: motion labels disagree with parts")
            graph = {(e["a"], e["b"]) for e in kin["graph_edges"]}
            missing = sum((min(a, b), max(a, b)) not in graph for a, b in kin["tree_edges"])
            if missing != kin["graph_violations"]:
                sys.exit(f"{oid}: {missing} tree edges missing from the graph, record says {kin['graph_violations']}")
            checked += 1
    print(f"{checked} samples of {len(seen)} objects: max point-to-surface {worst_dist:.2e} m, max /tf diff {worst_tf:.2e}")
    if worst_dist > 1e-4 or worst_tf > 1e-5:
        sys.exit("MISMATCH")


if __name__ == "__main__":
    main()
