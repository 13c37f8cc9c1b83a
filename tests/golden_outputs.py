"""Record what the drivers and the front end produce, and check a later tree produces the same.

Not a pytest module (a trial takes minutes): a tool for performance work that must not change
behaviour. `record DIR` on the reference tree, then `compare DIR` after each change:

    python tests/golden_outputs.py record /tmp/golden      # on main
    python tests/golden_outputs.py compare /tmp/golden     # on the branch

What is recorded (as .npz, no pickle):
- decoder: the mock's Standard, Express and Sensitivity streams, clean and with corrupted bytes
  (flips, drops, inserts), fed in chunks of 1..4096 bytes: every event field and every counter;
- trial: `record_trial(paper-experiment, 0, seed=1)`: every Scan, every ScanDetections the nodes
  made, the events, the odometry, the counts and every driver counter at the end;
- frontend: detections of the benchmark's synthetic scans (787 and 394 beams).
Integers, strings and the decoded samples must match exactly; floats computed from detections
(detections and the observation events) within 1e-12.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FLOAT_TOL = 1e-12
# float leaves computed from detections (the fits may round differently); all else is exact
TOLERANT = (".detections.", "trial.events.", "fe.")


NODES_FIELDS = (
    "answer_type",
    "sync_flag",
    "quality",
    "angle_z_q14",
    "dist_mm_q2",
    "t",
    "restart",
    "rejected_bytes",
    "records",
)


def flatten(obj, prefix: str, out: dict[str, np.ndarray]) -> None:
    """Every leaf of `obj` as a numpy array under a dotted key."""
    if type(obj).__name__ == "Nodes":  # a dataclass on main, a lazily decoded batch later
        out[f"{prefix}.__type__"] = np.array("Nodes")
        for name in NODES_FIELDS:
            flatten(getattr(obj, name), f"{prefix}.{name}", out)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out[f"{prefix}.__type__"] = np.array(type(obj).__name__)
        for f in dataclasses.fields(obj):
            flatten(getattr(obj, f.name), f"{prefix}.{f.name}", out)
    elif isinstance(obj, dict):
        out[f"{prefix}.__keys__"] = np.array(sorted(map(str, obj)))
        for k in sorted(obj, key=str):
            flatten(obj[k], f"{prefix}.{k}", out)
    elif isinstance(obj, (list, tuple)):
        out[f"{prefix}.__len__"] = np.array(len(obj))
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}.{i}", out)
    elif isinstance(obj, enum.Enum):
        out[prefix] = np.array(f"{type(obj).__name__}.{obj.name}")
    elif isinstance(obj, np.ndarray):
        out[prefix] = obj.copy()
        out[f"{prefix}.__dtype__"] = np.array(str(obj.dtype))
    elif obj is None:
        out[prefix] = np.array("None")
    elif isinstance(obj, bytes):
        out[prefix] = np.frombuffer(obj, np.uint8).copy()
    elif isinstance(obj, (bool, int, float, str, np.generic)):
        out[prefix] = np.array(obj)
        out[f"{prefix}.__dtype__"] = np.array(type(obj).__name__)
    else:
        raise TypeError(f"{prefix}: cannot record {type(obj)!r}")


# --- decoder streams ---------------------------------------------------------------------------
def _streams() -> dict[str, bytes]:
    from benchmarks.bench_lidar import record
    from dcl_hil.drivers.rplidar import protocol as P

    out = {}
    for name, frame, kind in (
        ("standard", P.encode_request(P.Command.SCAN), 0x81),
        ("express", P.encode_express_scan(0), 0x82),
        ("sensitivity", P.encode_express_scan(3), 0x84),
    ):
        body, _ = record(frame, 3.0)
        out[name] = P.encode_stream_descriptor(kind) + body
    return out


def _corrupt(data: bytes, rng: np.random.Generator) -> bytes:
    buf = bytearray(data)
    for _ in range(60):
        i = int(rng.integers(8, len(buf) - 1))
        op = int(rng.integers(3))
        if op == 0:
            buf[i] ^= 1 << int(rng.integers(8))
        elif op == 1:
            del buf[i : i + int(rng.integers(1, 6))]
        else:
            buf[i:i] = bytes(rng.integers(0, 256, int(rng.integers(1, 6)), dtype=np.uint8))
    return bytes(buf)


def decoder_record() -> dict[str, np.ndarray]:
    from dcl_hil.drivers.rplidar import protocol as P

    out: dict[str, np.ndarray] = {}
    rng = np.random.default_rng(7)
    for name, clean in _streams().items():
        for variant, data in (("clean", clean), ("corrupt", _corrupt(clean, rng))):
            for chunk in (1, 7, 115, 131, 1024, 4096, "random"):
                dec = P.Decoder()
                asm = P.ScanAssembler(name)
                events, scans = [], []
                pos, t = 0, 1.0
                sizes = np.random.default_rng(3)
                while pos < len(data):
                    n = int(sizes.integers(1, 600)) if chunk == "random" else chunk
                    t += n * dec.byte_time + float(sizes.random()) * 1e-3
                    evs = dec.feed(data[pos : pos + n], t)
                    pos += n
                    for ev in evs:
                        if isinstance(ev, P.Nodes):
                            scans.extend(asm.push(ev))
                    events.extend(evs)
                key = f"dec.{name}.{variant}.{chunk}"
                flatten(events, f"{key}.events", out)
                flatten(scans, f"{key}.scans", out)
                counters = {
                    "rejected": dict(dec.rejected),
                    "bytes_fed": dec.bytes_fed,
                    "bytes_decoded": dec.bytes_decoded,
                    "capsules_unpaired": dec.capsules_unpaired,
                    "buffered": dec.buffered,
                    "scans_dropped": asm.scans_dropped,
                }
                flatten(counters, f"{key}.counters", out)
    return out


# --- one trial through the whole byte path -----------------------------------------------------
def trial_record() -> dict[str, np.ndarray]:
    import dcl_hil.node as node_mod
    from dcl_hil.estimator.frontend import pipeline
    from dcl_hil.experiment.trial import record_trial
    from dcl_hil.scenario import load_scenario

    detections: list = []
    driver_counts: dict = {}
    detect = pipeline.CylinderDetector.detect
    close = node_mod.RobotNode.close

    def detect_and_keep(self, scan):
        found = detect(self, scan)
        detections.append(found)
        return found

    def close_and_count(self):
        lidar, md49 = self.lidar, self.md49
        entry: dict = {"node": dict(self.counts)}
        odo = self.odometer
        entry["odometer"] = {"baselines": odo.baselines, "rejected": odo.rejected}
        if lidar is not None:
            d = lidar.decoder
            entry["lidar"] = {
                "rejected": dict(d.rejected),
                "bytes_fed": d.bytes_fed,
                "bytes_decoded": d.bytes_decoded,
                "capsules_unpaired": d.capsules_unpaired,
                "buffered": d.buffered,
                "scans_dropped": lidar._assembler.scans_dropped if lidar._assembler else -1,
            }
        if md49 is not None:
            r = md49.reader
            entry["md49"] = {
                k: (dict(v) if isinstance(v, dict) else v)
                for k, v in vars(r).items()
                if isinstance(v, (int, float, dict)) and not k.startswith("_")
            }
            entry["md49"]["reconnects"] = md49.reconnects
        driver_counts[str(self.robot)] = entry
        close(self)

    pipeline.CylinderDetector.detect = detect_and_keep
    node_mod.RobotNode.close = close_and_count
    try:
        rec = record_trial(load_scenario("paper-experiment"), 0, seed=1)
    finally:
        pipeline.CylinderDetector.detect = detect
        node_mod.RobotNode.close = close
    out: dict[str, np.ndarray] = {}
    flatten(rec.scans, "trial.scans", out)
    flatten(rec.events, "trial.events", out)
    flatten(rec.odometry, "trial.odometry", out)
    flatten(dict(rec.counts), "trial.counts", out)
    flatten(rec.wire_bytes, "trial.wire", out)
    flatten(detections, "trial.detections", out)
    flatten(driver_counts, "trial.drivers", out)
    return out


# --- front end on the benchmark's scans --------------------------------------------------------
def frontend_record() -> dict[str, np.ndarray]:
    from dcl_hil.estimator.frontend import CylinderClass, CylinderDetector, FrontEndConfig
    from tests.synthetic_scans import Floorplan, synthetic_scan

    rng = np.random.default_rng(0)
    world = Floorplan.room(
        6,
        7,
        [(4.5, 3.9, 0.06), (3.8, 2.6, 0.05), (5.0, 4.7, 0.1), (1.0, 1.0, 0.05), (5.85, 2.0, 0.06)],
    )
    classes = (
        CylinderClass("robot", 0.06),
        CylinderClass("post", 0.05),
        CylinderClass("pillar", 0.1),
    )
    out: dict[str, np.ndarray] = {}
    for occlusion in ("reject", "inflate"):
        detector = CylinderDetector(FrontEndConfig(cylinders=classes, occlusion=occlusion))
        for beams in (787, 394):
            found = []
            for k in range(60):
                pose = (1.0 + 4.0 * rng.random(), 1.0 + 5.0 * rng.random(), 6.0 * rng.random())
                if k < 20:
                    pose = (3.0, 3.5, 0.3)
                scan = synthetic_scan(world, pose, rng, step=math.radians(360 / beams))
                found.append(detector.detect(scan))
            flatten(found, f"fe.{occlusion}.{beams}", out)
    return out


PARTS = {"decoder": decoder_record, "frontend": frontend_record, "trial": trial_record}


def _same(key: str, a: np.ndarray, b: np.ndarray) -> str | None:
    if a.dtype != b.dtype or a.shape != b.shape:
        return f"{key}: dtype/shape {a.dtype}{a.shape} != {b.dtype}{b.shape}"
    if a.dtype.kind == "f" and any(part in key for part in TOLERANT):
        if not np.allclose(a, b, rtol=0.0, atol=FLOAT_TOL, equal_nan=True):
            return f"{key}: max |diff| {np.nanmax(np.abs(a - b)):.3g}"
        return None
    equal = np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    return None if equal else f"{key}: differs"


def main() -> int:
    if len(sys.argv) < 3 or sys.argv[1] not in ("record", "compare"):
        asked = bool({"-h", "--help"} & set(sys.argv[1:]))
        usage = f"usage: golden_outputs.py record|compare DIR [{' '.join(PARTS)} ...]"
        print(f"{__doc__}\n{usage}", file=sys.stdout if asked else sys.stderr)
        return 0 if asked else 2
    cmd, folder = sys.argv[1], Path(sys.argv[2])
    parts = sys.argv[3:] or list(PARTS)
    folder.mkdir(parents=True, exist_ok=True)
    bad = 0
    for part in parts:
        got = PARTS[part]()
        path = folder / f"{part}.npz"
        if cmd == "record":
            np.savez_compressed(path, **got)
            print(f"{part}: recorded {len(got)} arrays to {path}")
            continue
        with np.load(path, allow_pickle=False) as ref:
            want = {k: ref[k] for k in ref.files}
        problems = [f"{k}: missing" for k in sorted(set(want) - set(got))]
        problems += [f"{k}: new" for k in sorted(set(got) - set(want))]
        problems += [p for k in sorted(set(want) & set(got)) if (p := _same(k, want[k], got[k]))]
        bad += len(problems)
        worst = max(
            (
                float(np.nan_to_num(np.abs(want[k] - got[k])).max(initial=0.0))
                for k in set(want) & set(got)
                if want[k].dtype.kind == "f" and want[k].shape == got[k].shape
            ),
            default=0.0,
        )
        print(f"{part}: {len(want)} arrays, {len(problems)} differences, max |Δfloat| {worst:.3g}")
        for p in problems[:20]:
            print("   ", p)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
