#!/usr/bin/env python3
"""E_type end to end under other ways of fusing the two networks' motion types, from the
dumps `khfarm eval --dump-predictions FILE` writes (issue 14: which source to trust on which
data).

    python3 scripts/motion_fusion.py DUMP.jsonl [DUMP.jsonl ...]

Every predicted-segmentation line of a dump holds, per predicted part, the graph network's
class probabilities (`predicted.gnn_motion_p`) and the segmentation branch's (the part's
`motion_p`), and the ground-truth part it was matched to (`matched_truth_node`). E_type is
counted as `eval` counts it: over matched predicted parts, the fused class against the
matched part's true type. Rules (class order static, rotating, translating, both):

- `gnn`, `seg`: one source alone (`eval --motion gnn|seg`);
- `linW`: (1 - W) x gnn + W x seg, the larger sum (`--motion both` is `lin0.7`);
- `logW`: (1 - W) x ln gnn + W x ln seg, the larger sum (a weighted product of experts:
  the source that is surer in log odds decides);
- `confident`: the source whose distribution has the lower entropy.

Parts that the run's sleeve rule slid (`predicted.sleeves`) keep the dumped type, so the rule
`eval` ran with reproduces its E_type exactly; under another rule a part that would then be
called rotating and slid is not known from the dump (the catalog's lamps: under 2 % of parts).
The root, and with it the tree, is not re-picked: Tree F1 is not recomputed.
"""
import argparse
import json
import math
import sys

CLASSES = 4


def argmax(scores):
    best = 0
    for c in range(1, CLASSES):
        if scores[c] > scores[best]:  # ties go to the lower class, as in khfarm
            best = c
    return best


def entropy(p):
    return -sum(x * math.log(max(x, 1e-12)) for x in p)


def rules():
    yield "gnn", lambda g, s: g
    yield "seg", lambda g, s: s
    for w in (0.5, 0.7):
        yield f"lin{w}", (lambda w: lambda g, s: [(1 - w) * a + w * b for a, b in zip(g, s)])(w)
    for w in (0.3, 0.5, 0.7):
        yield f"log{w}", (
            lambda w: lambda g, s: [
                (1 - w) * math.log(max(a, 1e-12)) + w * math.log(max(b, 1e-12)) for a, b in zip(g, s)
            ]
        )(w)
    yield "confident", lambda g, s: g if entropy(g) <= entropy(s) else s


def e_type(lines, fuse):
    """(percent wrong overall, {category: percent wrong}, matched parts)."""
    wrong = total = 0
    by_category = {}
    for line in lines:
        predicted, truth = line["predicted"], line["truth"]
        slid = set(predicted.get("sleeves", []))
        for i, t in enumerate(predicted["matched_truth_node"]):
            if t is None:
                continue
            if i in slid:
                motion = predicted["motion"][i]
            else:
                motion = argmax(fuse(predicted["gnn_motion_p"][i], predicted["parts"][i]["motion_p"]))
            miss = motion != truth["motion"][t]
            total += 1
            wrong += miss
            cell = by_category.setdefault(line["category"], [0, 0])
            cell[0] += 1
            cell[1] += miss
    pct = lambda a, b: 100.0 * a / b if b else 0.0
    return pct(wrong, total), {k: pct(v[1], v[0]) for k, v in sorted(by_category.items())}, total


def main():
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dumps", nargs="+", metavar="DUMP.jsonl", help="a file from `khfarm eval --dump-predictions`")
    for path in parser.parse_args().dumps:
        try:
            with open(path) as f:
                lines = [json.loads(l) for l in f if l.strip()]
        except (OSError, json.JSONDecodeError) as e:
            sys.exit(f"motion_fusion.py: {path}: {e}")
        lines = [l for l in lines if l.get("segmentation") == "predicted"]
        if not lines:
            sys.exit(f"motion_fusion.py: {path}: no end-to-end lines (run eval without --gt-segmentation)")
        categories = sorted({l["category"] for l in lines})
        header = f"{'rule':<10} {'E_type %':>8}" + "".join(f" {c[:16]:>16}" for c in categories)
        rows = []
        for name, fuse in rules():
            overall, per, total = e_type(lines, fuse)
            rows.append(f"{name:<10} {overall:8.2f}" + "".join(f" {per.get(c, 0.0):16.2f}" for c in categories))
        print(f"{path}: {len(lines)} samples, {total} matched parts")
        print(header)
        print("\n".join(rows))


if __name__ == "__main__":
    main()
