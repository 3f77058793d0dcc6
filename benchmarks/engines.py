"""Benchmark: the prior's convolutions under several engines, against this CPU's FMA peak.

    .venv/bin/python benchmarks/engines.py [--threads 1] [--size 376x541] [--repeats 5]
    .venv/bin/python -m pip install onnxruntime openvino onnx     # optional: the two runtimes' rows

One proximal operator of the shipped CF-HQS model (``cf-hqs-n1``: conv2d prior, 4 convolutions
3×3, F = 48, the 5×5 views × 3 colours stacked as 75 channels), ``L + δ·Res(L)`` from an NCHW
``L`` to an NCHW result as an NCHW data step needs it, on a random light field of ``--size``, under:
torch eager (NCHW) with glibc's default allocator; eager with :func:`recon.engine.tune_allocator`;
channels-last (weights and feature maps NHWC, L converted on the way in and out); channels-last
through the iteration (L already NHWC and the result left NHWC, as :class:`recon.unrolled.UnrolledHQS`
runs inference on the CPU: no conversion; the weights as loaded); ``torch.compile`` (inductor,
weights frozen); ONNX Runtime; OpenVINO (fp32). The three runtimes compute Res(L) and torch adds
it. Each call is timed in CPU time of the whole process (user + sys, so page faults and spinning
threads count), the engines in turn within each of ``--repeats`` rounds, and the medians printed:
GFLOP/s (2 FLOP per multiply-add, of the convolutions only), % of the FMA peak
(``benchmarks/fma_peak.py``, median of 3 runs, per core × threads), sys time and minor faults per
call, max |difference| from eager, and the CPU seconds the priors of one 376×541 light field take
(K = 8 calls, scaled from ``--size``). An engine missing here (no onnxruntime, no C++ compiler for
inductor) gets a row saying why.
"""
from __future__ import annotations

import argparse
import io
import resource
import statistics
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

LF = (376, 541)


def _usage():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime, r.ru_minflt


def conv_flop(residual: torch.nn.Module, h: int, w: int) -> int:
    """FLOP (2 per multiply-add) of the residual's convolutions on an ``h × w`` input."""
    return sum(2 * m.out_channels * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1] * h * w
               for m in residual.modules() if isinstance(m, torch.nn.Conv2d))


def build_onnxruntime(residual, x, threads):
    import onnxruntime as ort

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(residual, (x[..., :32, :32],), buf, dynamo=False, input_names=["x"], output_names=["y"],
                          dynamic_axes={"x": {2: "h", 3: "w"}, "y": {2: "h", 3: "w"}}, opset_version=17)
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(buf.getvalue(), so, providers=["CPUExecutionProvider"])
    xn = x.numpy()
    return lambda: torch.from_numpy(sess.run(None, {"x": xn})[0])     # a fresh array per call


def build_openvino(residual, x, threads):
    import openvino as ov

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = ov.convert_model(residual, example_input=x[..., :32, :32], input=[(1, x.shape[1], -1, -1)])
    compiled = ov.Core().compile_model(model, "CPU", {"INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1,
                                                      "INFERENCE_PRECISION_HINT": "f32",
                                                      "PERFORMANCE_HINT": "LATENCY"})
    req = compiled.create_infer_request()
    xn = x.numpy()
    return lambda: torch.from_numpy(req.infer({0: xn})[0])     # the request's own buffer


def build_compile(residual, x, threads):
    import torch._inductor.config as inductor

    inductor.freezing = True          # weights as constants: inductor packs them for oneDNN
    fn = torch.compile(residual)
    fn(x)
    return lambda: fn(x)


def main() -> None:
    from benchmarks import fma_peak
    from recon import engine
    from recon.models import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--size", default=f"{LF[0]}x{LF[1]}", help="HxW of the input (default the 376x541 light field)")
    ap.add_argument("--repeats", type=int, default=5, help="rounds; medians are printed")
    ap.add_argument("--model", default="cf-hqs-n1", help="shipped model (or path) whose first prior is timed")
    ap.add_argument("--skip", nargs="*", default=[], help="engines to leave out (compile, onnxruntime, openvino)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    h, w = (int(v) for v in a.size.lower().split("x"))
    net = load_model(a.model)
    K = net.config.iterations
    residual = net.prox[0].residual.eval()
    flop = conv_flop(residual, h, w)
    x = torch.rand(1, net.config.channels, h, w, generator=torch.Generator().manual_seed(0))
    print(f"{a.model}: {type(residual).__name__} F = {net.config.features}, {net.config.channels} channels, "
          f"K = {K}; input {h}x{w}, {flop / 1e9:.2f} GFLOP per call; {a.threads} thread(s)", flush=True)
    pk = fma_peak.peak(threads=max(a.threads, 1), repeats=3)
    per_core = pk[1]["gflops"] if pk else None
    peak = per_core * a.threads if per_core else None
    if pk:
        print(f"FMA peak {per_core:.1f} GFLOP/s per core ({pk[1]['flop_per_cycle']:.1f} FLOP/cycle x "
              f"{pk[1]['ghz']:.2f} GHz), {a.threads} core(s): {peak:.1f} GFLOP/s", flush=True)

    def timed(fn):
        u0, s0, f0 = _usage()
        t = time.perf_counter()
        y = fn()
        wall = time.perf_counter() - t
        u1, s1, f1 = _usage()
        return y, dict(cpu=u1 - u0 + s1 - s0, sys=s1 - s0, faults=f1 - f0, wall=wall)

    samples: dict[str, list[dict]] = {}
    setup: dict[str, float] = {}
    missing: dict[str, str] = {}
    with torch.no_grad():
        prox = net.prox[0]
        delta = prox.delta.detach()
        ref = prox(x)
        outputs = {}
        # glibc's default allocator first: the tuning below cannot be undone in this process
        name = "eager, default allocator"
        prox(x)
        for _ in range(a.repeats):
            y, s = timed(lambda: prox(x))
            samples.setdefault(name, []).append(s)
        outputs[name] = y
        engine.tune_allocator()
        cl_res = load_model(a.model).prox[0].residual.eval().to(memory_format=torch.channels_last)

        def update(r):          # L + δ·Res(L) in one pass, in NCHW whatever Res(L)'s layout
            return torch.addcmul(x, r, delta, out=torch.empty_like(x))

        x_cl = x.contiguous(memory_format=torch.channels_last)
        fns = {"eager": lambda: prox(x), "channels-last": lambda: update(cl_res(x)),
               "channels-last through the iteration": lambda: prox(x_cl)}
        builders = {"compile": build_compile, "onnxruntime": build_onnxruntime, "openvino": build_openvino}
        for name, build in builders.items():
            if name in a.skip:
                continue
            t = time.perf_counter()
            try:
                res = build(residual, x, a.threads)
                fns[name] = lambda res=res: update(res())
            except Exception as e:    # a missing package or compiler: a row saying so
                missing[name] = f"{type(e).__name__}: {str(e).splitlines()[0][:90] if str(e) else ''}"
                continue
            setup[name] = time.perf_counter() - t
            print(f"{name}: ready in {setup[name]:.1f} s", flush=True)
        for fn in fns.values():
            fn()                      # warm-up: primitives, caches, the heap
        for r in range(a.repeats):
            for name, fn in fns.items():
                y, s = timed(fn)
                samples.setdefault(name, []).append(s)
                outputs[name] = y
            print(f"round {r + 1}/{a.repeats} done", flush=True)

    scale = LF[0] * LF[1] / (h * w) * K
    print(f"\nmedians of {a.repeats}; per call = one prior on {h}x{w}; per light field = {K} calls at "
          f"{LF[0]}x{LF[1]}{'' if (h, w) == LF else ' (scaled)'}")
    head = ("| engine | GFLOP/s (CPU time) | % of FMA peak | CPU s per call | sys s per call | minor faults "
            "per call | wall s per call | max abs diff vs eager | convs per light field (CPU s) | setup s |")
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for name, ss in samples.items():
        med = {k: statistics.median(s[k] for s in ss) for k in ss[0]}
        gf = flop / med["cpu"] / 1e9
        pct = f"{100 * gf / peak:.0f} %" if peak else "–"
        diff = (outputs[name] - ref).abs().max().item()
        print(f"| {name} | {gf:.1f} | {pct} | {med['cpu']:.3f} | {med['sys']:.3f} | {med['faults']:.0f} | "
              f"{med['wall']:.3f} | {diff:.1e} | {med['cpu'] * scale:.2f} | {setup.get(name, 0):.1f} |")
    for name, why in missing.items():
        print(f"| {name} | not available here: {why} |")


if __name__ == "__main__":
    main()
