"""Where stage 2's time goes on onnxruntime, and whether its two encoder branches gain
from running side by side (docs/benchmarks.md, "Stage 2's profile"):
``python docs/scripts/stage2-profile.py DIR`` with DIR an export (``smallobstacle export
--out DIR``). Random inputs of the graph's size (the cost does not depend on them);
prints the mean time per operator type and the 12 dearest nodes (one thread, ORT's
profiler), then five rounds of 10 runs each of: 2 intra-op threads (the backend's
setting), the parallel executor with 2 inter-op threads of 1, and 1 thread."""

import collections
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort


def session(path: str, intra: int, inter: int = 1, parallel: bool = False,
            profile: bool = False) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads, opts.inter_op_num_threads = intra, inter
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.enable_profiling = profile
    if profile:  # the profiler's JSON in the temporary directory, not here
        opts.profile_file_prefix = str(Path(tempfile.gettempdir()) / "stage2-profile")
    if parallel:
        opts.execution_mode = ort.ExecutionMode.ORT_PARALLEL
    return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])


def main(export_dir: str) -> None:
    path = f"{export_dir}/stage2.onnx"
    probe = session(path, 1, profile=True)
    feeds = {i.name: np.random.default_rng(0).random(
        [d if isinstance(d, int) else 1 for d in i.shape]).astype(np.float32)
        for i in probe.get_inputs()}
    print({k: list(v.shape) for k, v in feeds.items()})
    for _ in range(20):
        probe.run(None, feeds)
    events = json.loads(open(probe.end_profiling()).read())
    runs = sum(e.get("name") == "model_run" for e in events)
    by_op, by_node = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            by_op[e["args"]["op_name"]] += e["dur"] / runs / 1000
            by_node[f'{e["name"][:-12]} {e["args"].get("output_type_shape", "")}'] += (
                e["dur"] / runs / 1000)
    total = sum(by_op.values())
    for op, ms in by_op.most_common(6):
        print(f"{op:16s} {ms:6.2f} ms {100 * ms / total:5.1f} %")
    for node, ms in by_node.most_common(12):
        print(f"{ms:6.2f} ms  {node[:110]}")
    modes = {"2 threads": session(path, 2), "parallel 2 x 1": session(path, 1, 2, True),
             "1 thread": session(path, 1)}
    for s in modes.values():
        for _ in range(3):
            s.run(None, feeds)
    times = {k: [] for k in modes}
    for _ in range(5):
        for name, s in modes.items():
            t = time.perf_counter()
            for _ in range(10):
                s.run(None, feeds)
            times[name].append((time.perf_counter() - t) * 100)
    for name, ms in times.items():
        print(f"{name:15s} " + " ".join(f"{m:.1f}" for m in ms) + " ms")


if __name__ == "__main__":
    main(sys.argv[1])
