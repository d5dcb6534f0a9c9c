"""Visual report of ``rotflow qa compare``: a PNG, or a self-contained HTML page.

One figure: the per-structure table, the per-slice Dice of every structure, and the
reference and test contours over the worst slices (on the CT when there is one).
The HTML page embeds that PNG (base64) and repeats the table as HTML text.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display, ever: the report is written to a file
import matplotlib.lines  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from rotflow_cli.errors import OutputError  # noqa: E402
from rotflow_cli.geometry.contours import extract_contours  # noqa: E402
from rotflow_cli.io.atomic import atomic_path, compound_suffix  # noqa: E402
from rotflow_cli.pipeline.qa.comparison import Comparison, StructureComparison  # noqa: E402

__all__ = ["REPORT_SUFFIXES", "check_report_suffix", "render_comparison", "write_report", "write_cohort_report"]

REPORT_SUFFIXES = (".png", ".html")
#: Rows of the table drawn in the figure (worst Dice first); the rest are in JSON/CSV.
MAX_TABLE_ROWS = 30
#: Structures with a line in the per-slice Dice plot (worst Dice first).
MAX_PLOT_LINES = 10
#: Overlay panels: the worst slice of each of the worst structures.
MAX_OVERLAYS = 6
#: Soft-tissue CT window (HU) under the overlays.
CT_WINDOW = (-160.0, 240.0)

_REF_COLOUR = "#1a9850"
_TEST_COLOUR = "#d01c8b"


def check_report_suffix(path: Path | str) -> None:
    """Raise :class:`OutputError` unless ``path`` ends in ``.png`` or ``.html``."""
    suffix = compound_suffix(Path(path))
    if suffix not in REPORT_SUFFIXES:
        raise OutputError(
            f"{path}: unknown report extension {suffix or '(none)'!r}; use .png or .html"
        )


def _fmt(x: float, digits: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _ml(x: float) -> str:
    """A volume in ml with digits that mean something: 2281, 45.3, 3.14, 0.052."""
    if x is None or not math.isfinite(x):
        return "n/a"
    for bound, spec in ((100, ".0f"), (10, ".1f"), (0.1, ".2f")):
        if abs(x) >= bound:
            return format(x, spec)
    return format(x, ".3f")


def _verdict(s: StructureComparison) -> str:
    return {True: "pass", False: "FAIL: " + "; ".join(s.failed), None: "no criteria"}[s.passed]


def _scored(structures) -> bool:
    return bool(structures) and structures[0].scored_slices is not None


def _table_rows(structures: list[StructureComparison], judged: bool = False, *, mean: bool = True) -> list[list[str]]:
    """One row per structure, then the mean over them (undefined values left out)."""
    scored = _scored(structures)
    rows = [
        [str(s.label), s.name[:24]] + ([str(s.scored_slices)] if scored else []) + [
            _fmt(s.dice), _fmt(s.hd95_mm), _fmt(s.msd_mm),
            _fmt(s.surface_dice), _fmt(s.apl_mm, 4), _ml(s.volume_ref_ml), _ml(s.volume_test_ml),
        ] + ([_verdict(s)[:40]] if judged else [])
        for s in structures
    ]
    if mean and len(structures) > 1:
        def m(attr):
            v = [getattr(s, attr) for s in structures if math.isfinite(getattr(s, attr))]
            return float(np.mean(v)) if v else math.nan

        rows.append(["", f"mean of {len(structures)}"] + ([str(sum(s.scored_slices for s in structures))] if scored else [])
                    + [_fmt(m("dice")), _fmt(m("hd95_mm")), _fmt(m("msd_mm")), _fmt(m("surface_dice")),
                       _fmt(m("apl_mm"), 4), _ml(m("volume_ref_ml")), _ml(m("volume_test_ml"))]
                    + ([f"{sum(s.passed is True for s in structures)} pass"] if judged else []))
    return rows


_HEADER = ["label", "name", "Dice", "HD95 mm", "MSD mm", "sDice", "APL mm", "V ref ml", "V test ml"]


def _header(comp: Comparison) -> list[str]:
    head = list(_HEADER)
    if _scored(comp.structures):
        head.insert(2, "slices scored")
    return head + (["thresholds"] if comp.judged else [])


def _legend(comp: Comparison) -> list[str]:
    """What each column means, for the reader of the report."""
    t = f"{comp.tolerance_mm:g}"
    out = [
        "Dice: overlap 2|R∩T| / (|R| + |T|), 1 is perfect.",
        "HD95: 95th percentile of the distances between the two contours (the larger direction), mm.",
        "MSD: mean distance between the two contours, both directions, mm.",
        f"sDice: surface Dice, the share of both contours within {t} mm of the other.",
        f"APL: added path length, the length of reference contour farther than {t} mm from the test: what would be redrawn, mm.",
        "V ref / V test: volumes of the whole structures, ml.",
    ]
    if _scored(comp.structures):
        out.append("slices scored: the slices the fill made (between drawn slices, not drawn); Dice and "
                   "the distances are measured on those slices only, each slice's contours in-plane.")
    else:
        out.append("Every slice of each structure is scored; distances on the 3-D surfaces.")
    if comp.judged:
        out.append("thresholds: pass or FAIL against --thresholds, with the failed criteria.")
    return out


def _by_dice(comp: Comparison) -> list[StructureComparison]:
    return sorted(comp.structures, key=lambda s: (s.dice, -s.label))


def _slice_of(volume: np.ndarray, axis: int, index: int) -> np.ndarray:
    return np.take(volume, index, axis=axis)


def _overlay(ax, comp: Comparison, s: StructureComparison, index: int) -> None:
    ref, test = comp.mask_pair(s.label)
    r = _slice_of(ref, comp.axis, index)
    t = _slice_of(test, comp.axis, index)
    sp = np.delete(np.asarray(comp.spacing, float), comp.axis)  # (row_mm, col_mm)
    both = r | t
    rows, cols = np.nonzero(both)
    margin = max(6, int(0.25 * max(np.ptp(rows) + 1, np.ptp(cols) + 1)))
    r0, r1 = max(rows.min() - margin, 0), min(rows.max() + margin + 1, r.shape[0])
    c0, c1 = max(cols.min() - margin, 0), min(cols.max() + margin + 1, r.shape[1])
    extent = (c0 * sp[1] - sp[1] / 2, (c1 - 0.5) * sp[1], (r1 - 0.5) * sp[0], r0 * sp[0] - sp[0] / 2)
    ct = comp.ct_image()
    if ct is not None:
        img = _slice_of(ct, comp.axis, index)[r0:r1, c0:c1]
        ax.imshow(img, cmap="gray", vmin=CT_WINDOW[0], vmax=CT_WINDOW[1], extent=extent,
                  interpolation="nearest")
    else:
        ax.imshow(np.full((r1 - r0, c1 - c0), 0.15), cmap="gray", vmin=0, vmax=1, extent=extent)
    for mask, colour, style in ((r, _REF_COLOUR, "-"), (t, _TEST_COLOUR, "--")):
        for c in extract_contours(mask[r0:r1, c0:c1]):
            c = np.vstack([c, c[:1]])
            ax.plot((c[:, 1] + c0) * sp[1], (c[:, 0] + r0) * sp[0], style, color=colour, lw=1.6)
    sl = next(x for x in s.slices if x.index == index)
    ax.set_title(
        f"{s.label} {s.name[:20]} — {comp.slice_name(index)}\nDice {_fmt(sl.dice)}, HD "
        + ("n/a" if not math.isfinite(sl.hd_mm) else f"{sl.hd_mm:.3g} mm")
        + f", {sl.area_ref_mm2:.0f} / {sl.area_test_mm2:.0f} mm²",
        fontsize=9,
    )
    if not _patient_axes(ax, comp, index, sp):
        ax.set_xlabel("mm from the image's first column", fontsize=7)
    ax.tick_params(labelsize=7)


def _patient_axes(ax, comp: Comparison, index: int, sp: np.ndarray) -> bool:
    """Label an overlay's axes in patient mm (the patient axis along each image axis), when
    the slice's rows and columns each run along one patient axis; False otherwise."""
    if comp.to_patient is None:
        return False
    base = [0.0, 0.0, 0.0]
    base[comp.axis] = float(index)
    inplane = [a for a in range(3) if a != comp.axis]  # (row axis, col axis)
    pts = [list(base) for _ in range(3)]
    pts[1][inplane[0]] += 1.0
    pts[2][inplane[1]] += 1.0
    try:
        p0, prow, pcol = comp.to_patient(np.array(pts))
    except Exception:  # noqa: BLE001 - a report without patient axes rather than none
        return False
    names = "xyz"
    for step, axis_set, mm in ((pcol - p0, ax.xaxis, sp[1]), (prow - p0, ax.yaxis, sp[0])):
        j = int(np.argmax(np.abs(step)))
        if abs(abs(step[j]) - np.linalg.norm(step)) > 1e-3 * np.linalg.norm(step):
            return False  # oblique: no single patient axis
        start, per_mm = float(p0[j]), float(step[j]) / mm
        axis_set.set_major_formatter(matplotlib.ticker.FuncFormatter(
            lambda v, _pos, s0=start, k=per_mm: f"{s0 + k * v:.0f}"))
        axis_set.set_label_text(f"{names[j]} (mm, patient)", fontsize=7)
    return True


def render_comparison(comp: Comparison, *, more_in: Sequence[str] = ()) -> Figure:
    """The report figure of a comparison (matplotlib, Agg)."""
    ordered = _by_dice(comp)
    table_structs = ordered[:MAX_TABLE_ROWS]
    overlays = []
    for s in ordered:
        if len(overlays) >= MAX_OVERLAYS or comp.mask_pair is None:
            break
        worst = s.worst_slices(1)
        if worst and worst[0].dice < 1.0:
            overlays.append((s, worst[0].index))
    n_over_rows = math.ceil(len(overlays) / 3)
    n_rows = len(table_structs) + (len(table_structs) > 1) + 1  # structures, mean, header
    table_h = 0.3 + 0.21 * n_rows
    heights = [table_h, 3.4] + [3.6] * n_over_rows
    legend = _legend(comp)
    legend_h = 0.17 * len(legend) + 0.3
    total_h = sum(heights) + 1.4 + legend_h
    fig = plt.figure(figsize=(13, total_h))
    gs = fig.add_gridspec(
        len(heights), 3, height_ratios=heights, hspace=0.4, wspace=0.25,
        top=1 - 0.8 / total_h, bottom=(0.6 + legend_h) / total_h, left=0.06, right=0.98,
    )
    fig.text(0.06, (legend_h - 0.1) / total_h, "\n".join(legend), fontsize=7.5, va="top", ha="left")
    fig.suptitle(
        f"rotflow qa compare — reference {Path(comp.reference).name} vs test {Path(comp.test).name}"
        f" (tolerance {comp.tolerance_mm:g} mm)",
        fontsize=12, y=1 - 0.25 / total_h,
    )

    ax = fig.add_subplot(gs[0, :])
    ax.axis("off")
    tab = ax.table(cellText=_table_rows(table_structs, comp.judged), colLabels=_header(comp), loc="upper center",
                   cellLoc="center", colLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8.5)
    tab.scale(1.0, 1.25)
    for (row, _col), cell in tab.get_celld().items():
        if row == 0:
            cell.set_facecolor("#dddddd")
    more = len(ordered) - len(table_structs)
    where = f"in the {'/'.join(more_in)}" if more_in else "in the table printed; --json or --csv writes them all"
    ax.set_title(
        "Per structure, worst Dice first" + (f" ({more} more {where})" if more else ""),
        fontsize=10,
    )

    ax = fig.add_subplot(gs[1, :])
    for s in ordered[:MAX_PLOT_LINES]:
        idx = [x.index for x in s.slices]
        if comp.slice_positions is not None:
            idx = [float(comp.slice_positions[i]) for i in idx]
        ax.plot(idx, [x.dice for x in s.slices], marker=".", ms=4, lw=1, label=f"{s.label} {s.name[:18]}")
    ax.set_ylim(-0.02, 1.02)
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("slice position (mm, patient)" if comp.slice_positions is not None
                  else f"slice index (array axis {'zyx'[comp.axis]})")
    ax.set_ylabel("Dice")
    ax.grid(alpha=0.3)
    shown = min(len(ordered), MAX_PLOT_LINES)
    ax.set_title(f"Per-slice Dice ({shown} worst structure{'s' if shown != 1 else ''})", fontsize=10)
    if shown:
        ax.legend(fontsize=7, ncol=2, loc="lower left")

    for i, (s, index) in enumerate(overlays):
        ax = fig.add_subplot(gs[2 + i // 3, i % 3])
        _overlay(ax, comp, s, index)
    if overlays:
        fig.legend(
            handles=[
                matplotlib.lines.Line2D([], [], color=_REF_COLOUR, lw=1.6, label="reference"),
                matplotlib.lines.Line2D([], [], color=_TEST_COLOUR, lw=1.6, ls="--", label="test"),
            ],
            loc="lower center", ncol=2, fontsize=9, frameon=False,
        )
    return fig


def _png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    return buf.getvalue()


#: How the report names each surface model of the distance metrics.
_SURFACE_TEXT = {
    "surfels": "surface elements weighted by their areas (DeepMind's surface-distance); "
    "distances corner to corner in mm",
    "voxels": "voxels with a face neighbour outside the mask, each counted once; distances "
    "centre to centre in mm",
}


def _html(comp: Comparison, png: bytes) -> str:
    rows = "\n".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
        for row in _table_rows(_by_dice(comp), comp.judged)
    )
    head = "".join(f"<th>{html.escape(h)}</th>" for h in _header(comp))
    b64 = base64.b64encode(png).decode("ascii")
    title = f"rotflow qa compare: {Path(comp.reference).name} vs {Path(comp.test).name}"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 8px;text-align:right}}th{{background:#ddd}}</style>
</head><body>
<h1>{html.escape(title)}</h1>
<p>Reference: {html.escape(comp.reference)}<br>Test: {html.escape(comp.test)}<br>
Tolerance (surface Dice, added path length): {comp.tolerance_mm:g} mm.
Surface: {_SURFACE_TEXT[comp.surface.value]}.</p>
<table><thead><tr>{head}</tr></thead><tbody>
{rows}
</tbody></table>
<ul style="font-size:90%">{"".join(f"<li>{html.escape(x)}</li>" for x in _legend(comp))}</ul>
<p><img alt="per-slice Dice and worst-slice overlays" src="data:image/png;base64,{b64}"></p>
</body></html>
"""


def write_report(comp: Comparison, path: Path | str, *, more_in: Sequence[str] = ()) -> None:
    """Write the report of ``comp`` to ``path`` (``.png`` or ``.html``), atomically.

    ``more_in``: the other outputs written (``"JSON"``, ``"CSV"``), where the structures the
    report's table leaves out can be read.
    """
    path = Path(path)
    check_report_suffix(path)
    fig = render_comparison(comp, more_in=more_in)
    try:
        png = _png_bytes(fig)
    finally:
        plt.close(fig)
    data = png if compound_suffix(path) == ".png" else _html(comp, png).encode("utf-8")
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from exc


#: The metrics of the cohort report's box plots, with their axis labels.
_COHORT_PANELS = (("dice", "Dice"), ("surface_dice", "surface Dice"), ("hd95_mm", "HD95 (mm)"),
                  ("msd_mm", "MSD (mm)"), ("apl_mm", "APL (mm)"))


def _number(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def write_cohort_report(rows: Sequence[dict], summary: dict, path: Path | str, *, tolerance_mm: float) -> None:
    """Box plots of a cohort (``qa compare --manifest``): one box per structure and metric
    over the cases (median, quartiles, whiskers at 1.5 IQR, outliers as points); ``.png`` or
    ``.html`` (the PNG embedded, with the per-structure summary as a table)."""
    path = Path(path)
    check_report_suffix(path)
    names = list(summary)
    n_cases = len({r["case"] for r in rows})
    fig, axes = plt.subplots(len(_COHORT_PANELS), 1, figsize=(max(6.0, 0.6 * len(names) + 2.5),
                                                              2.3 * len(_COHORT_PANELS) + 0.8), squeeze=False)
    fig.suptitle(f"rotflow qa compare: cohort of {n_cases} case(s), {len(names)} structure(s)", fontsize=11)
    for ax, (metric, label) in zip(axes[:, 0], _COHORT_PANELS):
        data = []
        for name in names:
            v = np.array([_number(r.get(metric)) for r in rows if str(r["name"]) == name])
            data.append(v[np.isfinite(v)])
        ax.boxplot([d if d.size else [np.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(names) + 1))
        ax.set_xticklabels([f"{n[:18]}\n(n={d.size})" for n, d in zip(names, data)], fontsize=7)
        ax.set_ylabel(label + (f" @ {tolerance_mm:g} mm" if metric in ("surface_dice", "apl_mm") else ""), fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    try:
        png = _png_bytes(fig)
    finally:
        plt.close(fig)
    if compound_suffix(path) == ".png":
        data = png
    else:
        head = "".join(f"<th>{h}</th>" for h in ("structure", "cases", *(lbl for _, lbl in _COHORT_PANELS)))
        body = []
        for name, ms in summary.items():
            cells = [html.escape(name), str(max(ms[m]["n"] for m in ms))]
            for metric, _ in _COHORT_PANELS:
                s = ms[metric]
                cells.append("n/a" if not s["n"] else
                             f"{s['mean']:.3g} / {s['median']:.3g} [{s['q1']:.3g}–{s['q3']:.3g}]")
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        b64 = base64.b64encode(png).decode("ascii")
        data = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>rotflow qa compare: cohort</title>
<style>body{{font-family:sans-serif;margin:1.5em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 8px;text-align:right}}th{{background:#ddd}}</style>
</head><body>
<h1>rotflow qa compare: cohort of {n_cases} case(s)</h1>
<p>Per structure over the cases: mean / median [first–third quartile]. Surface Dice and
added path length (APL) at {tolerance_mm:g} mm. Box plots: the box spans the quartiles, the line
is the median, whiskers reach 1.5 IQR, points beyond are single cases.</p>
<table><thead><tr>{head}</tr></thead><tbody>
{chr(10).join(body)}
</tbody></table>
<p><img alt="box plots per structure and metric" src="data:image/png;base64,{b64}"></p>
</body></html>
""".encode()
    try:
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from exc
