"""Export the DLR-HIT Hand II geometry from ``service.hand`` into the client's JSON data file.

The client SDK may not import ``service`` (it is a separate distribution), yet its pictures
draw the hand with the server's forward kinematics. This script writes everything that FK
needs, as exact numbers (``repr`` floats round-trip), into
``clients/python/ffhflow_client/hand_geometry.json``:

- ``T_base_palm`` / ``T_palm_base``: the fixed grasp frame ``palm_link`` in ``base_link``;
- per finger the root origin of joint 0, then the origins of joints 1..3 (same for every
  finger); every joint turns about its local +z axis;
- the fingertip offset in the distal link;
- the 15 -> 20 coupling (``<F>_3 = <F>_2``) as an index table, joint names and limits;
- the collision boxes (link, origin, half extents) the pictures draw.

Run from the repository root::

    .venv/bin/python clients/python/tools/export_hand_geometry.py          # write
    .venv/bin/python clients/python/tools/export_hand_geometry.py --check  # exit 1 if stale

``tests/clients/test_hand_geometry.py`` checks the committed file is up to date and that the
client FK matches ``service.hand.forward_kinematics`` to 1e-9.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
OUTPUT = Path(__file__).resolve().parents[1] / "ffhflow_client" / "hand_geometry.json"
SCHEMA_VERSION = 1


def _matrix(value: Any) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(value, dtype=np.float64)]


def build_geometry() -> dict[str, Any]:
    """The geometry document, from ``service.hand`` (imported here, never by the client)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from service.hand import joints as hj
    from service.hand import kinematics as hk
    from service.hand.params import HAND_PARAMS, origin_matrix, translation_matrix
    from service.hand.urdf import LINK_NAMES, collision_shapes

    if any(j.origin is None for j in HAND_PARAMS.joints[1:]):
        raise RuntimeError("joints 1..3 need fixed origins")
    coupling = [int(i) for i in hj._EXPAND_INDEX]
    return {
        "schema_version": SCHEMA_VERSION,
        "generated_by": "clients/python/tools/export_hand_geometry.py from service.hand",
        "hand": "dlr-hit-ii",
        "grasp_frame": "palm_link",
        "units": "metres, radians; 4x4 matrices row-major",
        "fingers": list(HAND_PARAMS.fingers),
        "link_names": list(LINK_NAMES),
        "joint_names_15": list(hj.JOINT_NAMES_15),
        "joint_names_20": list(hj.JOINT_NAMES_20),
        "lower_15": [float(x) for x in hj.LOWER_15],
        "upper_15": [float(x) for x in hj.UPPER_15],
        "coupling_20_from_15": coupling,
        "coupling_note": "q20[i] = q15[coupling_20_from_15[i]]: <F>_3 copies <F>_2 (1:1)",
        "joint_axis": [0.0, 0.0, 1.0],
        "approach_axis": [float(x) for x in hk.APPROACH_AXIS],
        "approach_note": "approach direction of a grasp, in palm_link (the palm's inner side)",
        "T_base_palm": _matrix(hk._T_BASE_PALM),
        "T_palm_base": _matrix(hk._T_PALM_BASE),
        "finger_root_origins": [_matrix(origin_matrix(r)) for r in HAND_PARAMS.finger_roots],
        "joint_origins": [
            _matrix(origin_matrix(j.origin)) for j in HAND_PARAMS.joints[1:] if j.origin is not None
        ],
        "tip_offset": _matrix(translation_matrix(HAND_PARAMS.tip_offset)),
        "chain_note": (
            "per finger: frame_0 = base @ finger_root_origin @ Rz(q0); frame_k = frame_(k-1) @ "
            "joint_origins[k-1] @ Rz(qk) for k = 1..3 (basecover, proximal, medial, distal); "
            "tip = distal @ tip_offset; base = palm_pose @ T_palm_base"
        ),
        "shapes": [
            {
                "name": s.name,
                "link": s.link,
                "kind": s.kind,
                "origin": _matrix(s.origin),
                "half_extents": [float(x) for x in s.half_extents],
            }
            for s in collision_shapes()
        ],
    }


def render(document: dict[str, Any]) -> str:
    """The file's exact text (stable key order, one trailing newline)."""
    return json.dumps(document, indent=1) + "\n"


TOLERANCE = 1e-12
"""Numbers closer than this count as equal in ``--check``: the last bits of the forward
kinematics differ between CPUs (a zero is -1.64e-17 on one Xeon, -1.44e-17 on another)."""


def same_geometry(a: object, b: object, tolerance: float = TOLERANCE) -> bool:
    """Equal JSON trees, numbers within ``tolerance``."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_geometry(a[k], b[k], tolerance) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(
            same_geometry(x, y, tolerance) for x, y in zip(a, b, strict=True)
        )
    if isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, int | float) and isinstance(b, int | float)):
            return False
        return abs(a - b) <= tolerance
    return a == b


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUTPUT, help="where to write the JSON")
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    text = render(build_geometry())
    if args.check:
        current = json.loads(args.out.read_text()) if args.out.is_file() else None
        if not same_geometry(current, json.loads(text)):
            sys.stderr.write(f"{args.out} is stale: run {Path(__file__).name}\n")
            return 1
        return 0
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
