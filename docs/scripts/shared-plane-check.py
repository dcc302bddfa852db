"""One ground plane per frame (issue 33): every plan of ``run``, ``eval`` and ``demo``
under the old code and the new, compared frame by frame.

    git worktree add /tmp/old 8c81c56
    .venv/bin/python docs/scripts/shared-plane-check.py --old /tmp/old/src \\
        --out runs/shared-plane-check data/sim-indoor-test data/sim-outdoor-test

Each data folder is also run *unmounted*: a copy (``OUT/unmounted/NAME``: meta.json
without ``camera_height_m`` / ``camera_pitch_deg``, the sequences linked) whose frames
carry no mounting, so ``run`` estimates it from the depth
(:class:`~smallobstacle.geometry.camera.CameraGeometry`) and the old code fitted the plane
once more per frame in the segmenter. Cases, each run with the old code and then the new
(``PYTHONPATH``, the same interpreter), as the CLI runs them:

* ``run --segmenter network|range --no-images`` on the folder and on its unmounted copy;
* ``eval --segmenter network|range|fused`` on both;
* ``demo`` (12 frames, the shipped model), unless ``--no-demo``.

Every plan is captured in the command's own process (``Pipeline.step`` wrapped) with the
segmentation's ``plane_source`` and the frame's mounting. Compared per frame: ``status``,
``destination``, ``path_px``, ``rotate_deg`` and the mounting; for ``eval`` also its
report (``fps`` left out). A frame whose plan differs is listed with its
``plane_source``, old and new (the old fused segmenter gave none): ``default`` marks the
2 cm rule's change (it no longer runs against the assumed ``model.hha_mounting``, issue
33 item 9), anything else would be the shared plane's. Prints one line per case and
writes ``OUT/report.json``; exit status 1 when any plan differs on a frame whose plane
was not the default.

``--max-frames N`` cuts every command to its first N frames (a quick look); ``--only``
picks cases by name. ``--new`` another checkout's ``src`` (e.g. the old commit with only
this change applied) isolates one change from the others made since.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

FIELDS = ("status", "destination", "path_px", "rotate_deg")
UNMOUNTED_KEYS = ("camera_height_m", "camera_pitch_deg")


def worker(record: str, argv: list[str]) -> int:
    """Run ``smallobstacle ARGV`` in this process with every plan recorded to ``record``."""
    from smallobstacle import pipeline
    from smallobstacle.cli import main

    plans = []
    step = pipeline.Pipeline.step

    def recorded(self, frame):
        result = step(self, frame)
        plan = result.plan.to_json()
        plans.append({**{k: plan[k] for k in FIELDS}, "name": frame.name,
                      "plane_source": result.seg.plane_source,
                      "mounting": [frame.camera_height_m, frame.camera_pitch_deg]})
        return result

    pipeline.Pipeline.step = recorded
    code = main(argv)
    Path(record).write_text(json.dumps({"argv": argv, "code": code, "plans": plans}))
    return code


def unmounted(data: Path, out: Path) -> Path:
    """``data`` without its mounting: ``out/NAME`` with meta.json stripped of the mounting
    keys and the sequence folders linked (a sequence's own meta.json must not add them)."""
    meta = json.loads((data / "meta.json").read_text())
    for seq in meta["sequences"]:
        own = data / seq / "meta.json"
        if own.exists() and any(k in json.loads(own.read_text()) for k in UNMOUNTED_KEYS):
            raise SystemExit(f"{own}: a sequence's own mounting; not supported here")
    copy = out / data.name
    copy.mkdir(parents=True, exist_ok=True)
    (copy / "meta.json").write_text(json.dumps(
        {k: v for k, v in meta.items() if k not in UNMOUNTED_KEYS}, indent=2))
    for seq in meta["sequences"]:
        link = copy / seq
        if not link.exists():
            link.symlink_to((data / seq).resolve())
    return copy


def launch(code_src: str, argv: list[str], record: Path) -> dict:
    """One command under the code at ``code_src``: its plans and its last JSON line."""
    env = {**os.environ, "PYTHONPATH": str(Path(code_src).resolve())}
    done = subprocess.run([sys.executable, __file__, "--worker", str(record), "--", *argv],
                          env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} ({code_src}): exit {done.returncode}\n"
                         f"{done.stderr[-2000:]}")
    result = json.loads(record.read_text())
    lines = [x for x in done.stdout.strip().splitlines() if x.startswith("{")]
    result["json"] = json.loads(lines[-1]) if lines else None
    return result


def max_offset(a: list, b: list) -> float:
    """The largest coordinate difference of two paths of the same length (px), else inf."""
    if len(a) != len(b):
        return float("inf")
    return max((abs(x - y) for p, q in zip(a, b, strict=True) for x, y in zip(p, q, strict=True)
                if x is not None and y is not None), default=0.0)


def compare(old: dict, new: dict) -> dict:
    """Frame by frame: which fields differ, where, and with which old plane source."""
    a, b = old["plans"], new["plans"]
    report = {"frames": [len(a), len(b)], "differ": {k: 0 for k in (*FIELDS, "mounting")},
              "frames_differing": [], "max_path_px_offset": 0.0}
    for k, (p, q) in enumerate(zip(a, b, strict=False)):
        fields = [f for f in (*FIELDS, "mounting") if p[f] != q[f]]
        for f in fields:
            report["differ"][f] += 1
        if fields:
            offset = max_offset(p["path_px"], q["path_px"])
            report["max_path_px_offset"] = max(report["max_path_px_offset"], offset)
            report["frames_differing"].append({"frame": k, "name": p["name"], "fields": fields,
                                               "old_plane_source": p["plane_source"],
                                               "new_plane_source": q["plane_source"],
                                               "path_px_offset": offset})
    if old.get("json") and "miou2" in old["json"]:  # eval: the metrics but the speed
        keys = sorted(set(old["json"]) - {"fps", "data"})
        report["eval_report_differs"] = [k for k in keys if old["json"][k] != new["json"].get(k)]
    return report


def cases(data: list[Path], out: Path, max_frames: int | None, demo: bool):
    """``(name, argv)`` of every command to compare (``run`` and ``demo`` get ``--out``)."""
    limit = [] if max_frames is None else ["--max-frames", str(max_frames)]
    for folder in data:
        for variant, path in (("mounted", folder), ("unmounted", unmounted(folder,
                                                                            out / "unmounted"))):
            for segmenter in ("network", "range"):
                yield (f"run {segmenter} {folder.name} {variant}",
                       ["run", "--source", str(path), "--segmenter", segmenter, "--no-images",
                        "--json", *limit])
            for segmenter in ("network", "range", "fused"):
                yield (f"eval {segmenter} {folder.name} {variant}",
                       ["eval", "--data", str(path), "--segmenter", segmenter, "--json",
                        *limit])
    if demo:
        yield "demo", ["demo", "--json"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="*", type=Path, help="smallobstacle-v1 folders")
    parser.add_argument("--old", default="/tmp/old/src", help="the old code's src folder")
    parser.add_argument("--new", default=str(Path(__file__).resolve().parents[2] / "src"),
                        help="the new code's src folder (default: this checkout's)")
    parser.add_argument("--out", type=Path, default=Path("runs/shared-plane-check"))
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--no-demo", action="store_true")
    parser.add_argument("--only", default=None, metavar="A,B",
                        help="only the cases whose name contains one of these (e.g. "
                             "'run ,eval fused,demo')")
    args = parser.parse_args()
    report, bad = {}, 0
    for k, (name, argv) in enumerate(cases(args.data, args.out, args.max_frames,
                                           not args.no_demo)):
        if args.only and not any(part in name for part in args.only.split(",")):
            continue
        runs = {}
        for code, src in (("old", args.old), ("new", args.new)):
            folder = args.out / code / f"case{k:02d}"
            command = argv if argv[0] == "eval" else [*argv, "--out", str(folder)]
            folder.mkdir(parents=True, exist_ok=True)
            runs[code] = launch(src, command, folder / "record.json")
        result = compare(runs["old"], runs["new"])
        result["command"] = argv
        report[name] = result
        sharing = [f for f in result["frames_differing"]
                   if "default" not in (f["old_plane_source"], f["new_plane_source"])]
        bad += len(sharing) + (result["frames"][0] != result["frames"][1])
        print(f"{name:<40} frames {result['frames'][1]:>4}  differing "
              f"{len(result['frames_differing']):>3} (default plane "
              f"{len(result['frames_differing']) - len(sharing)}, other {len(sharing)})  "
              f"{result['differ']}  max path offset {result['max_path_px_offset']:.2f} px"
              + (f"  eval report differs: {result['eval_report_differs']}"
                 if result.get("eval_report_differs") else ""), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        sys.exit(worker(sys.argv[2], sys.argv[4:]))
    sys.exit(main())
