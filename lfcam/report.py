"""Self-contained HTML reports: ``lfcam demo``'s ``report.html`` and ``lfcam bench``'s ``bench.html``.

A page is one file: every image is embedded as a base64 PNG data URI, there is no script, style
sheet or font from elsewhere, so it opens in any browser from disk, with no server, and can be
mailed or moved alone. Figures are drawn with matplotlib (Agg); the sentences that say what the
numbers mean are computed from them (:func:`plain_sentences`), never written by hand.
"""
from __future__ import annotations

import base64
import html
import io
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 2px 8px; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
tr.front td { font-weight: bold; }
.ok { color: #0a6b0a; font-weight: bold; } .bad { color: #a00; font-weight: bold; }
.lead { font-size: 1.05em; background: #f6f8fa; padding: 0.6em 1em; border-left: 4px solid #2a7; }
img { max-width: 100%; } figure { margin: 0.6em 0; } figcaption { font-size: 0.85em; color: #555; }
.small { font-size: 0.85em; color: #555; }
.row { display: flex; gap: 1.2em; align-items: flex-start; flex-wrap: wrap; }
img.px { image-rendering: pixelated; }
"""


def esc(x) -> str:
    return html.escape(str(x))


def png_data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def img_tag(png: bytes | str | Path, alt: str, width: int | None = None, pixelated: bool = False) -> str:
    """An ``<img>`` holding ``png`` (bytes, or a PNG file to read) as a data URI; ``width`` in CSS px
    (``pixelated``: enlarged without smoothing, for light field views)."""
    data = Path(png).read_bytes() if isinstance(png, (str, Path)) else png
    w = f' width="{width}"' if width else ""
    c = ' class="px"' if pixelated else ""
    return f'<img src="{png_data_uri(data)}" alt="{esc(alt)}"{w}{c}>'


def fig_png(fig, dpi: int = 90) -> bytes:
    """A matplotlib figure as PNG bytes (and closed)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def rgb_png(img: np.ndarray) -> bytes:
    """An 8-bit RGB array ``[H, W, 3]`` as PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("cannot encode the image as PNG")
    return buf.tobytes()


def page(title: str, body: str) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head><body>\n<h1>{esc(title)}</h1>\n{body}\n"
            f"<p class=\"small\">Written by lfcam on {stamp}.</p>\n</body></html>\n")


def write_page(path: str | Path, title: str, body: str) -> Path:
    from lfio.atomic import atomic_path

    path = Path(path)
    with atomic_path(path, suffix=".html") as tmp:
        tmp.write_text(page(title, body), encoding="utf-8")
    return path


# --- what the bench numbers mean ------------------------------------------------------------------

def _pick(results):
    """The group (scene, N) to speak about: the largest N of the first scene."""
    from recon.bench import groups

    g = groups(results)
    if not g:
        return None, []
    key = max(g, key=lambda k: (k[0] == next(iter(g))[0], k[1]))
    return key, g[key]


def plain_sentences(results) -> list[str]:
    """Two sentences that say what a bench means, computed from its numbers.

    1. The learned configuration to use (the most accurate one on the Pareto front that is faster
       than the most accurate hqs-tv; else the most accurate learned one on the front) against
       that hqs-tv: the gain in dB and the speed ratio.
    2. Where min-norm stands: the first data step of every HQS method, from V = 0.
    """
    from recon.bench import pareto_front

    key, g = _pick(results)
    if not g:
        return ["No configuration was measured."]
    scene, N = key
    out = []
    tv = [r for r in g if r.config.method == "hqs-tv"]
    learned = [r for r in pareto_front(g) if r.config.learned]
    if tv and learned:
        best_tv = max(tv, key=lambda r: r.psnr)
        faster = [r for r in learned if r.seconds_per_lf < best_tv.seconds_per_lf]
        pick = max(faster or learned, key=lambda r: r.psnr)
        gain = pick.psnr - best_tv.psnr
        ratio = best_tv.seconds_per_lf / pick.seconds_per_lf
        speed = f"{ratio:.0f}× its speed" if ratio >= 1.5 else (
            f"{ratio:.1f}× its speed" if ratio >= 1 else f"{1 / ratio:.1f}× its time")
        word = "better" if gain >= 0 else "worse"
        out.append(f"On {scene} with N = {N}, {pick.config.method.upper()} ({pick.config.label}) is "
                   f"{abs(gain):.1f} dB {word} than the classical baseline hqs-tv ({best_tv.config.label}, "
                   f"{best_tv.psnr:.1f} dB) at {speed}.")
    elif learned:
        pick = max(learned, key=lambda r: r.psnr)
        out.append(f"On {scene} with N = {N}, the best learned configuration on the front is "
                   f"{pick.config.label} at {pick.psnr:.1f} dB ({pick.seconds_per_lf:.1f} s per light field).")
    mn = [r for r in g if r.config.method == "min-norm"]
    if mn:
        best = max(g, key=lambda r: r.psnr)
        out.append(f"min-norm ({mn[0].psnr:.1f} dB, {best.psnr - mn[0].psnr:.1f} dB below the best) is the first "
                   f"data step of every HQS method, taken from V = 0: the first iterate, not a method to use.")
    return out


def claim_lines(results, margin_db: float = 2.0) -> list[str]:
    """Per scene and N: does every learned configuration on the front beat hqs-tv by ≥ ``margin_db``
    while being faster than every hqs-tv configuration?"""
    from recon.bench import claim

    rows = claim(results, margin_db)
    lines = []
    by = {}
    for r in rows:
        by.setdefault((r["scene"], r["n_shots"]), []).append(r)
    for (scene, N), rs in by.items():
        held = sum(r["holds"] for r in rs)
        gains = [r["gain_db"] for r in rs]
        vs_best = sum(r["gain_db"] >= margin_db and r["speedup_vs_best"] > 1 for r in rs)
        lines.append(f"{scene}, N = {N}: {held} of {len(rs)} learned configurations on the front beat the best "
                     f"hqs-tv by ≥ {margin_db:g} dB while faster than the fastest hqs-tv; {vs_best} of {len(rs)} "
                     f"while faster than that best hqs-tv (gains {min(gains):+.1f} to {max(gains):+.1f} dB, speed-ups "
                     f"over the fastest hqs-tv {min(r['speedup'] for r in rs):.1f}× to "
                     f"{max(r['speedup'] for r in rs):.1f}×)")
    return lines


def results_table(results) -> str:
    """A plain-text table of a bench, grouped by scene and N; * marks the Pareto front."""
    from recon.bench import groups, pareto_front

    lines = []
    for (scene, N), g in groups(results).items():
        front = {id(r) for r in pareto_front(g)}
        lines.append(f"\n{scene}, N = {N}")
        lines.append(f"  {'configuration':<34} {'PSNR':>8} {'EPI-SSIM':>9} {'s/LF':>9}")
        for r in sorted(g, key=lambda r: r.seconds_per_lf):
            mark = "*" if id(r) in front else ("·" if r.config.anytime else " ")
            lines.append(f"{mark} {r.config.label:<34} {r.psnr:>6.2f}dB {r.epi_ssim:>9.4f} {r.seconds_per_lf:>9.2f}")
    lines.append("\n* on the Pareto front   · anytime iterate V_k off the front (not trained as an output, or beaten)")
    return "\n".join(lines)


def bench_html(results, chart: bytes | str | Path | None, threads: int) -> str:
    """The body of a bench page: what was measured, the chart, the sentences, the claim, the table."""
    from recon.bench import REFERENCE_SHAPE, groups, machine, pareto_front

    parts = []
    scenes = list(dict.fromkeys(r.scene for r in results))
    shape = results[0].shape if results else (5, 5, 0, 0)
    clock = "CPU time" if results and results[0].clock == "cpu" else "wall-clock time"
    parts.append(f"<p>Machine: <b>{esc(machine())}</b>; torch threads: <b>{threads}</b>; {clock}. Scenes: "
                 f"{esc(', '.join(scenes))}, {shape[2]}×{shape[3]} px, 5×5 views, noiseless shots of independent ψ. "
                 f"Seconds are per light field of {REFERENCE_SHAPE[0]}×{REFERENCE_SHAPE[1]} px × 5×5 views "
                 f"(the time measured on the crop, scaled by the number of pixels).</p>")
    parts.append("<div class=\"lead\">" + "<br>".join(esc(s) for s in plain_sentences(results)) + "</div>")
    if chart is not None:
        parts.append(f"<figure>{img_tag(chart, 'speed against accuracy chart')}<figcaption>PSNR against seconds per "
                     "light field (log scale). Colour: method; marker: N; black step line: the Pareto front of each N "
                     "(no configuration is both faster and more accurate than a point on it); thick grey line through "
                     "ringed points: the model ladder draft → standard → best, each model at its shipped settings; "
                     "thin lines: each unrolled model's anytime curve, its iterates V_1 … V_K stopped after k "
                     "iterations, into its own output (hollow: not trained as outputs).</figcaption></figure>")
    claims = claim_lines(results)
    if claims:
        parts.append("<h2>Do the learned configurations on the front beat hqs-tv?</h2><ul>"
                     + "".join(f"<li>{esc(c)}</li>" for c in claims) + "</ul>")
    parts.append("<h2>Every configuration</h2><p class=\"small\">Bold: on the Pareto front of its scene and N. "
                 "Anytime iterates (k = …) are the unrolled model stopped early; they are kept off the front unless "
                 "the model was trained with a loss on every iterate.</p>")
    for (scene, N), g in groups(results).items():
        front = {id(r) for r in pareto_front(g)}
        rows = []
        for r in sorted(g, key=lambda r: r.seconds_per_lf):
            cls = ' class="front"' if id(r) in front else ""
            rows.append(f"<tr{cls}><td class=\"l\">{esc(r.config.label)}</td><td>{r.psnr:.2f}</td>"
                        f"<td>{r.epi_ssim:.4f}</td><td>{r.seconds:.3f}</td><td>{r.seconds_per_lf:.2f}</td></tr>")
        parts.append(f"<h3>{esc(scene)}, N = {N}</h3><table><tr><th class=\"l\">configuration</th><th>PSNR (dB)</th>"
                     "<th>EPI-SSIM</th><th>s (crop)</th><th>s per light field</th></tr>" + "".join(rows) + "</table>")
    return "\n".join(parts)


def write_bench_page(path: str | Path, results, chart: str | Path | None = None, threads: int = 1) -> Path:
    """``bench.html`` beside the chart (``chart`` relative to the page's folder, or absolute)."""
    path = Path(path)
    c = None if chart is None else (Path(chart) if Path(chart).is_absolute() else path.parent / chart)
    return write_page(path, "lfcam bench: speed against accuracy", bench_html(results, c, threads))


# --- the demo page -----------------------------------------------------------------------------------

def error_and_psnr_png(rec: np.ndarray, truth: np.ndarray, vmax: float = 0.15) -> bytes:
    """Absolute error of the central view (mean over RGB) and the per-view PSNR map, side by side."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recon.metrics import per_view_psnr

    U, V = truth.shape[:2]
    err = np.abs(rec[U // 2, V // 2] - truth[U // 2, V // 2]).mean(-1)
    pv = per_view_psnr(rec, truth)
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.2), gridspec_kw={"width_ratios": [1.6, 1]})
    im = axes[0].imshow(err, cmap="magma", vmin=0, vmax=vmax)
    axes[0].set_title("|error|, central view (mean of RGB)", fontsize=9)
    axes[0].axis("off")
    fig.colorbar(im, ax=axes[0], fraction=0.04)
    finite = pv[np.isfinite(pv)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    im2 = axes[1].imshow(np.where(np.isfinite(pv), pv, hi), cmap="viridis", vmin=lo, vmax=max(hi, lo + 1e-3))
    for u in range(U):
        for v in range(V):
            axes[1].text(v, u, f"{pv[u, v]:.1f}", ha="center", va="center", fontsize=7, color="white")
    axes[1].set_title("PSNR per view (dB); rows u, columns v", fontsize=9)
    axes[1].set_xticks(range(V))
    axes[1].set_yticks(range(U))
    fig.colorbar(im2, ax=axes[1], fraction=0.046)
    fig.tight_layout()
    return fig_png(fig)


def calibration_verdict(meta: dict) -> tuple[bool, list[str]]:
    """``(trustworthy, lines)`` from a calibration's meta: the rule of the calibration report (stage
    repeatability not flagged, flat field reproduced to < 5 % RMS, no warnings) and its residuals."""
    r = meta.get("residuals", {})
    rep = meta.get("repeatability", {}) or {}
    warnings = list(meta.get("warnings", []))
    flat = r.get("flat_field_rms")
    trust = (not rep.get("flagged", False)) and flat is not None and flat < 0.05 and not warnings
    lines = [f"model written: {(meta.get('model') or {}).get('kind', '?')}"]
    if flat is not None:
        lines.append(f"flat field reproduced by Σψ to {flat:.3%} RMS (threshold 5 %)")
    if r.get("led_gain_solve_rms") is not None:
        lines.append(f"LED gain solve residual: {r['led_gain_solve_rms']:.3%}")
    if r.get("parametric_fit_rms") is not None:
        lines.append(f"parametric fit residual (against the per-pixel data): {r['parametric_fit_rms']:.3%}")
    held = r.get("held_out") or {}
    if held.get("per_pixel") is not None:
        lines.append(f"held-out residual: per-pixel {held['per_pixel']:.3%}, parametric {held.get('parametric', float('nan')):.3%}"
                     f" -> {held.get('choice', '?')}")
    if rep:
        lines.append("stage repeatability: " + ("FLAGGED" if rep.get("flagged") else "within tolerance"))
    lines += [f"warning: {w}" for w in warnings]
    return trust, lines


def demo_html(*, intro: str, rows: Sequence[dict], truth: np.ndarray, recons: Sequence[tuple[dict, np.ndarray]],
              calibration_meta: dict | None, calibration_png: str | Path | None, timings: dict[str, float],
              bench_results=None, bench_chart: bytes | str | Path | None = None, bench_note: str = "") -> str:
    """The body of the demo page.

    ``rows``: the summary table (method, psi, psnr, ssim, epi_ssim, seconds); ``recons``: (row,
    light field) per reconstruction, in the same order; ``timings``: seconds per stage.
    """
    from recon.pipeline import preview

    parts = [f"<p>{intro}</p>"]
    sentences = []
    calibrated = [r for r in rows if r["psi"] == "calibrated"] or list(rows)
    if calibrated:
        best = max(calibrated, key=lambda r: r["psnr"])
        s = (f"From the calibrated ψ, {best['method']} reconstructs the scene best: {best['psnr']:.1f} dB PSNR, "
             f"EPI-SSIM {best['epi_ssim']:.3f}, in {best['seconds']:.1f} s")
        true = [r for r in rows if r["psi"] == "true" and r["method"] == best["method"]]
        if true:
            cost = true[0]["psnr"] - best["psnr"]
            s += f"; with the bench's true ψ it reaches {true[0]['psnr']:.1f} dB, so " + (
                f"calibration costs {cost:.2f} dB" if cost >= 0 else
                f"the two agree (the calibrated ψ does {-cost:.2f} dB better, by chance)")
        sentences.append(s + ".")
        tv = [r for r in calibrated if r["method"] == "hqs-tv"]
        if tv and best["method"] != "hqs-tv":
            gain, ratio = best["psnr"] - tv[0]["psnr"], tv[0]["seconds"] / max(best["seconds"], 1e-9)
            sentences.append(f"The classical baseline hqs-tv reaches {tv[0]['psnr']:.1f} dB in {tv[0]['seconds']:.1f} s: "
                             f"{best['method']} is {gain:.1f} dB better at {ratio:.1f}× its speed on this capture.")
    if bench_results:
        # the bench measures noiseless shots of independent ψ, not the capture above: say so
        sentences += [("In the quick bench below (noiseless shots, independent ψ): " + x[0].lower() + x[1:])
                      if i == 0 else x for i, x in enumerate(plain_sentences(bench_results))]
    if sentences:
        parts.append("<div class=\"lead\">" + "<br>".join(esc(s) for s in sentences) + "</div>")
    # results table
    t = ["<table><tr><th class=\"l\">method</th><th class=\"l\">ψ</th><th>PSNR (dB)</th><th>SSIM</th>"
         "<th>EPI-SSIM</th><th>time (s)</th></tr>"]
    for r in rows:
        t.append(f"<tr><td class=\"l\">{esc(r['method'])}</td><td class=\"l\">{esc(r['psi'])}</td>"
                 f"<td>{r['psnr']:.2f}</td><td>{r['ssim']:.4f}</td><td>{r['epi_ssim']:.4f}</td>"
                 f"<td>{r['seconds']:.1f}</td></tr>")
    parts.append("<h2>How well</h2>" + "".join(t) + "</table><p class=\"small\">PSNR: global over all views and "
                 "RGB, values in [0, 1]; calibrated ψ is what a user gets, true ψ (the bench's own) shows what "
                 "calibration costs. Time: the whole <code>lfcam reconstruct</code> run.</p>")
    # views
    parts.append("<h2>What it reconstructed</h2><p class=\"small\">Each picture: the central view, a horizontal "
                 "EPI below it (the row marked red, across the views v) and a vertical EPI to the right (the column "
                 "marked blue, across the views u). Straight, sharp EPI lines mean correct parallax.</p>")
    def view(lf, alt):
        img = preview(lf)
        return img_tag(rgb_png(img), alt, width=min(2 * img.shape[1], 520), pixelated=True)

    parts.append(f"<h3>truth</h3><figure>{view(truth, 'truth')}</figure>")
    for row, lf in recons:
        name = f"{row['method']} ({row['psi']} ψ): {row['psnr']:.2f} dB"
        parts.append(f"<h3>{esc(name)}</h3><div class=\"row\"><figure>{view(lf, name)}</figure>"
                     f"<figure>{img_tag(error_and_psnr_png(lf, truth), 'error map and per-view PSNR of ' + name)}"
                     f"</figure></div>")
    # calibration
    parts.append("<h2>Calibration</h2>")
    if calibration_meta is not None:
        trust, lines = calibration_verdict(calibration_meta)
        verdict = ('<span class="ok">TRUSTWORTHY</span>' if trust
                   else '<span class="bad">CHECK THE WARNINGS</span>')
        parts.append(f"<p>Verdict: {verdict}</p><ul>" + "".join(f"<li>{esc(x)}</li>" for x in lines) + "</ul>")
    if calibration_png is not None and Path(calibration_png).is_file():
        parts.append(f"<figure>{img_tag(calibration_png, 'calibration report')}<figcaption>the calibration report "
                     "(residual maps, LED gains, geometry)</figcaption></figure>")
    # timings
    total = sum(timings.values())
    t = ["<table><tr><th class=\"l\">stage</th><th>seconds</th><th>share</th></tr>"]
    for k, v in timings.items():
        t.append(f"<tr><td class=\"l\">{esc(k)}</td><td>{v:.1f}</td><td>{v / total:.0%}</td></tr>" if total else "")
    t.append(f"<tr><td class=\"l\"><b>total</b></td><td><b>{total:.1f}</b></td><td></td></tr>")
    parts.append("<h2>How fast</h2>" + "".join(t) + "</table>")
    if bench_results:
        parts.append("<h2>Speed against accuracy</h2>")
        if bench_note:
            parts.append(f"<p class=\"small\">{esc(bench_note)}</p>")
        if bench_chart is not None:
            parts.append(f"<figure>{img_tag(bench_chart, 'speed against accuracy chart')}<figcaption>PSNR against "
                         "seconds per light field (376×541 px × 5×5 views, log scale) for the configurations a user can "
                         "pick; black: the Pareto front.</figcaption></figure>")
        claims = claim_lines(bench_results)
        if claims:
            parts.append("<ul>" + "".join(f"<li>{esc(c)}</li>" for c in claims) + "</ul>")
        parts.append(f"<pre class=\"small\">{esc(results_table(bench_results))}</pre>")
    return "\n".join(parts)
