"""Roofline helpers for `vtt bench learner` (not a command: the leading underscore keeps it
out of `vtt bench`).

- `count_step(fn, batch)`: one call of an update under torch's `FlopCounterMode` (forward and
  backward; the CPU flash-attention kernels added, which torch's table lacks) and a dispatch
  mode that records every matmul's shape, dtype and operand layout;
- `profile_step(fn, batch, device)`: one call under `torch.profiler`, its time grouped into
  `BUCKETS` (self time of each op, so nothing counts twice); on the CPU what no op accounts
  for is Python (and the profiler's own cost), on CUDA it is time the GPU sat idle;
- `matmul_bound(shapes, throughput)`: seconds the recorded matmuls take at the speed the
  machine gives each shape alone (`bench.matmul.time_matmul`).
"""

from __future__ import annotations

from collections.abc import Callable

BUCKETS = ("matmul", "conv", "attention", "layer_norm", "elementwise", "optimiser", "copies",
           "autograd", "python")

_MATMUL_OPS = ("aten.mm", "aten.addmm", "aten.bmm", "aten.baddbmm")


def _flop_class(op: str) -> str:
    if op in _MATMUL_OPS:
        return "matmul"
    if "conv" in op:
        return "conv"
    if "attention" in op:
        return "attention"
    return "other"


def _custom_flops():
    """FLOP formulas for the CPU SDPA kernels (torch's table only has the CUDA ones)."""
    import torch
    from torch.utils import flop_counter as fc

    aten = torch.ops.aten

    def fwd(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return fc.sdpa_flop_count(query_shape, key_shape, value_shape)

    def bwd(grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None,
            **kwargs) -> int:
        return fc.sdpa_backward_flop_count(grad_out_shape, query_shape, key_shape, value_shape)

    mapping = {}
    for name, fn in (("_scaled_dot_product_flash_attention_for_cpu", fwd),
                     ("_scaled_dot_product_flash_attention_for_cpu_backward", bwd)):
        if hasattr(aten, name):
            mapping[getattr(aten, name)] = fn
    return mapping


def _layout(t) -> str:
    """'t' when a matmul operand is a transposed view in memory, else 'n'."""
    return "t" if t.dim() >= 2 and t.stride(-1) != 1 and t.stride(-2) == 1 else "n"


def _shape_recorder():
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    aten = torch.ops.aten

    class MatmulShapes(TorchDispatchMode):
        """Records (m, k, n, batch, layout, dtype) -> calls of every mm/addmm/bmm/baddbmm."""

        def __init__(self) -> None:
            super().__init__()
            self.calls: dict[tuple, int] = {}

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            packet = func.overloadpacket
            pair = None
            if packet in (aten.mm, aten.bmm):
                pair = args[0], args[1]
            elif packet in (aten.addmm, aten.baddbmm):
                pair = args[1], args[2]
            if pair is not None:
                a, b = pair
                batch = a.shape[0] if a.dim() == 3 else 0
                key = (int(a.shape[-2]), int(a.shape[-1]), int(b.shape[-1]), int(batch),
                       _layout(a) + _layout(b), a.dtype)
                self.calls[key] = self.calls.get(key, 0) + 1
            return func(*args, **(kwargs or {}))

    return MatmulShapes()


def count_step(fn: Callable, batch) -> dict:
    """FLOPs of one `fn(batch)` (forward + backward + optimiser), by op and by class, and the
    matmul shapes it ran, largest share first."""
    from torch.utils.flop_counter import FlopCounterMode

    from bench.matmul import dtype_name

    recorder = _shape_recorder()
    counter = FlopCounterMode(display=False, custom_mapping=_custom_flops())
    with counter, recorder:
        fn(batch)
    by_op = {str(op): int(v) for op, v in counter.get_flop_counts().get("Global", {}).items()}
    classes = {c: 0 for c in ("matmul", "conv", "attention", "other")}
    for op, v in by_op.items():
        classes[_flop_class(op)] += v
    shapes = []
    for (m, k, n, b, layout, dtype), calls in recorder.calls.items():
        flop = 2 * m * k * n * max(b, 1) * calls
        shapes.append({"m": m, "k": k, "n": n, "batch": b, "layout": layout,
                       "dtype": dtype_name(dtype), "calls": calls, "gflop": flop / 1e9})
    shapes.sort(key=lambda s: -s["gflop"])
    return {"gflop": sum(by_op.values()) / 1e9,
            "gflop_by_op": {op: v / 1e9 for op, v in sorted(by_op.items())},
            "gflop_by_class": {c: v / 1e9 for c, v in classes.items()},
            "matmul_shapes": shapes}


def shape_key(s: dict) -> tuple:
    return (s["m"], s["k"], s["n"], s["batch"], s["layout"], s["dtype"])


def top_shapes(shapes: list[dict], coverage: float = 0.9, limit: int = 12) -> list[dict]:
    """The largest shapes that together hold `coverage` of the matmul FLOPs (at most `limit`)."""
    total = sum(s["gflop"] for s in shapes)
    out, acc = [], 0.0
    for s in shapes:
        if len(out) >= limit or (total > 0 and acc >= coverage * total):
            break
        out.append(s)
        acc += s["gflop"]
    return out


def matmul_bound(shapes: list[dict], throughput: dict[tuple, float]) -> dict:
    """Seconds the matmuls take at their measured throughput: the timed shapes exactly, the
    rest at the FLOP-weighted throughput of the timed ones."""
    total = sum(s["gflop"] for s in shapes)
    timed = [s for s in shapes if shape_key(s) in throughput]
    timed_gflop = sum(s["gflop"] for s in timed)
    seconds = sum(s["gflop"] / throughput[shape_key(s)] for s in timed)
    if timed_gflop <= 0:
        return {"seconds": None, "gflop_per_s": None, "coverage": 0.0}
    rate = timed_gflop / seconds
    seconds += (total - timed_gflop) / rate
    return {"seconds": seconds, "gflop_per_s": rate, "coverage": timed_gflop / total}


def bucket_of(name: str, device_kernel: bool = False) -> str:
    """The `BUCKETS` entry of a profiler event (an aten op, a record_function, a kernel)."""
    n = name.lower()
    if n.startswith("optimizer.") or "adam" in n or "_foreach" in n or "lerp" in n:
        return "optimiser"  # the Adam steps and the target critic's soft update
    if "attention" in n or "softmax" in n or "fmha" in n or "flash" in n:
        return "attention"
    if "layer_norm" in n or "layernorm" in n:
        return "layer_norm"
    if "conv" in n or "cudnn" in n:
        return "conv"
    if any(s in n for s in ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm",
                            "aten::matmul", "aten::linear", "aten::addmv", "gemm", "xmma",
                            "cutlass", "sm90_", "sm80_", "ampere_", "cublas")):
        return "matmul"
    if n.startswith("autograd::") or (not n.startswith("aten::") and "backward" in n
                                      and not device_kernel):
        return "autograd"  # the engine's per-node bookkeeping
    if any(s in n for s in ("copy", "aten::to", "clone", "contiguous", "aten::cat",
                            "aten::stack", "index", "pin_memory", "memcpy", "memset",
                            "fill_", "zero_", "aten::zeros", "aten::ones", "aten::empty",
                            "repeat", "slice_backward", "select_backward", "catarraybatched")):
        return "copies"
    return "elementwise"  # activations, losses, reductions, sampling, the rest of aten


def profile_step(fn: Callable, batch, device) -> dict:
    """Seconds of one `fn(batch)` per bucket (they sum to the profiled wall time)."""
    import time

    import torch
    from torch.profiler import ProfilerActivity, profile

    cuda = device.type == "cuda"
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    with profile(activities=activities) as prof:
        start = time.perf_counter()
        fn(batch)
        if cuda:
            torch.cuda.synchronize(device)
        wall = time.perf_counter() - start
    buckets = {b: 0.0 for b in BUCKETS}
    busy = 0.0
    for evt in prof.key_averages():
        if cuda:
            if getattr(evt, "device_type", None) != torch.autograd.DeviceType.CUDA:
                continue
            us = float(getattr(evt, "self_device_time_total", 0.0))
            kernel = True
        else:
            us = float(evt.self_cpu_time_total)
            kernel = False
        if us <= 0:
            continue
        seconds = us / 1e6
        buckets[bucket_of(evt.key, kernel)] += seconds
        busy += seconds
    # CPU: time outside every op is the Python around them (and the profiler's cost);
    # CUDA: time the GPU ran no kernel (waiting for the host: Python, launches, syncs).
    buckets["python"] += max(0.0, wall - busy)
    return {"wall_s": wall, "buckets_s": buckets,
            "timeline": "gpu kernels" if cuda else "cpu ops (self time)"}
