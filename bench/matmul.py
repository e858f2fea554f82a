"""`vtt bench matmul`: the machine's measured matmul peak (GFLOP/s), fp32 and bf16.

    vtt bench matmul --threads 2 --preset paper --json
    vtt bench matmul --device cuda --json

Times `a @ b` for large square sizes and for the token-wise Linear shapes of a preset's
encoder (the rows of one model-step batch: B x (S+1) frames x 40 tokens, and of one CPU encode
chunk), in fp32 and bf16, at `--threads` torch threads, each shape repeated until
`--min-time` seconds have passed (after one warm-up product). `peak_gflop_per_s[dtype]` is the
best of all shapes of that dtype: the roofline's ceiling in `vtt bench learner`, which also
times the exact matmul shapes of its own steps with `time_matmul`. On CUDA, fp32 means full
fp32 (TF32 stays off, as in the learner). The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys

from services.errors import UserError

COMMAND = ("bench", "matmul")
HELP = "measure the matmul peak (GFLOP/s) in fp32 and bf16 at a thread count: the roofline ceiling"

DTYPES = ("fp32", "bf16")


def torch_dtype(name: str):
    import torch

    table = {"fp32": torch.float32, "float32": torch.float32, "bf16": torch.bfloat16,
             "bfloat16": torch.bfloat16}
    if name not in table:
        raise ValueError(f"unknown dtype {name!r}; use fp32 or bf16")
    return table[name]


def dtype_name(dtype) -> str:
    import torch

    return {torch.float32: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}.get(
        dtype, str(dtype).replace("torch.", ""))


def time_matmul(m: int, k: int, n: int, dtype: str = "fp32", device: str = "cpu",
                batch: int = 0, layout: str = "nn", min_time: float = 0.2,
                max_reps: int = 1000) -> dict:
    """Seconds and GFLOP/s of one (batch x) (m, k) @ (k, n) product of `dtype` on `device`.

    `layout` says which operands are transposed in memory ("nn", "tn", "nt", "tt": the first
    letter the left operand), as the backward pass's products are; `batch` > 0 times a bmm.
    2*m*k*n FLOPs per product (times the batch)."""
    import time

    import torch

    dev = torch.device(device)
    dt = torch_dtype(dtype)
    gen = torch.Generator(device="cpu").manual_seed(0)
    lead = (batch,) if batch else ()

    def operand(rows: int, cols: int, transposed: bool):
        shape = (*lead, cols, rows) if transposed else (*lead, rows, cols)
        t = torch.randn(shape, generator=gen).to(dev, dt)
        return t.transpose(-2, -1) if transposed else t

    a = operand(m, k, layout[0] == "t")
    b = operand(k, n, layout[1] == "t")
    out = torch.empty((*lead, m, n), device=dev, dtype=dt)

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    mul = torch.bmm if batch else torch.mm
    mul(a, b, out=out)  # warm-up (and kernel choice)
    sync()
    reps, start = 0, time.perf_counter()
    elapsed = 0.0
    while reps < max_reps and (elapsed < min_time or reps < 2):
        mul(a, b, out=out)
        reps += 1
        if dev.type == "cuda" and reps < 8 and elapsed == 0.0:
            continue  # a few launches before the first synchronisation
        sync()
        elapsed = time.perf_counter() - start
    sync()
    elapsed = time.perf_counter() - start
    flop = 2.0 * m * k * n * max(batch, 1)
    seconds = elapsed / reps
    return {"m": m, "k": k, "n": n, "batch": batch, "layout": layout, "dtype": dtype,
            "reps": reps, "seconds": seconds, "gflop": flop / 1e9,
            "gflop_per_s": flop / seconds / 1e9}


def model_shapes(preset_name: str) -> list[tuple[str, int, int, int]]:
    """(name, m, k, n) of the token-wise Linears of a preset's VTT: the rows of one model
    step's frames (B x (S+1) x tokens) and of one CPU encode chunk, widths from the config."""
    from vtt.config import preset

    cfg = preset(preset_name, device="cpu")
    f = cfg.fusion
    d = f.embed_dim
    hidden = int(d * f.mlp_ratio)
    tokens = (f.image_size // f.patch_size) ** 2 + 4  # image, 2 tactile, align, contact
    rows = cfg.latent.batch_size * (cfg.seq_len + 1) * tokens
    chunk_rows = max(1, cfg.encode_chunk) * tokens
    return [
        ("qkv", rows, d, 3 * d),
        ("mlp_up", rows, d, hidden),
        ("mlp_down", rows, hidden, d),
        ("proj", rows, d, d),
        ("chunk_mlp_up", chunk_rows, d, hidden),
    ]


def measure(device: str = "cpu", dtypes: tuple[str, ...] = DTYPES,
            square: tuple[int, ...] = (1024, 2048), preset_name: str | None = "paper",
            min_time: float = 0.3, log=None) -> dict:
    """Time the square sizes and a preset's model shapes in each dtype; the peak per dtype."""
    rows = []
    shapes = [(f"square_{s}", s, s, s) for s in square]
    if preset_name:
        shapes += model_shapes(preset_name)
    for dtype in dtypes:
        for name, m, k, n in shapes:
            r = time_matmul(m, k, n, dtype, device, min_time=min_time)
            r["name"] = name
            rows.append(r)
            if log is not None:
                print(f"  {dtype} {name:<14} {m:>6}x{k:<5}x{n:<5} {r['gflop_per_s']:>9.1f} GFLOP/s",
                      file=log, flush=True)
    peak = {dt: max(r["gflop_per_s"] for r in rows if r["dtype"] == dt) for dt in dtypes}
    return {"results": rows, "peak_gflop_per_s": peak}


def load_peak(path: str) -> dict:
    """The result of `vtt bench matmul --json` saved in `path` (the JSON alone, or the
    command's whole stdout, whose last line is the JSON)."""
    from pathlib import Path

    text = Path(path).read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        lines = [ln for ln in text.splitlines() if ln.strip().startswith("{")]
        if not lines:
            raise ValueError(f"{path} holds no JSON of `vtt bench matmul --json`") from None
        data = json.loads(lines[-1])
    if "peak_gflop_per_s" not in data:
        raise ValueError(f"{path}: no peak_gflop_per_s field")
    return data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", help="cpu, cuda[:N] or auto")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--dtypes", default="fp32,bf16", help="comma-separated: fp32, bf16")
    parser.add_argument("--square", default=None,
                        help="comma-separated square sizes (default 1024,2048 on the CPU, "
                             "4096,8192 on CUDA)")
    parser.add_argument("--preset", default="paper",
                        help="also time this preset's token-Linear shapes ('none': skip)")
    parser.add_argument("--min-time", type=float, default=0.3, help="seconds per shape")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import os

    import torch

    from vtt.agent import resolve_device

    if args.threads < 1 or not args.min_time > 0:
        raise UserError("--threads must be >= 1 and --min-time > 0")
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    dtypes = tuple(d.strip() for d in args.dtypes.split(",") if d.strip())
    for d in dtypes:
        torch_dtype(d)
    if args.square:
        square = tuple(int(s) for s in args.square.split(",") if s.strip())
    else:
        square = (4096, 8192) if device.type == "cuda" else (1024, 2048)
    preset_name = None if args.preset in ("", "none") else args.preset
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"bench matmul: device={device} ({name}) threads={args.threads} dtypes={dtypes} "
          f"square={square} preset={preset_name}", file=sys.stderr, flush=True)
    out = measure(str(device), dtypes, square, preset_name, args.min_time, log=sys.stderr)
    result = {"device": str(device), "device_name": name, "threads": args.threads,
              "cpu_count": os.cpu_count(), "min_time": args.min_time, **out}
    print(f"{'dtype':<6} {'shape':<14} {'m x k x n':>20} {'GFLOP/s':>10}")
    for r in out["results"]:
        print(f"{r['dtype']:<6} {r['name']:<14} {r['m']:>7}x{r['k']:>5}x{r['n']:<6} "
              f"{r['gflop_per_s']:>10.1f}")
    print("peak: " + ", ".join(f"{d} {v:.1f} GFLOP/s" for d, v in out["peak_gflop_per_s"].items()))
    if args.json:
        print(json.dumps(result))
    return 0
