"""Evaluation reports as text: the protocols, their titles, the markdown of one report and
the second table of `evaluate.compare` (body parts, PCK, visibility, uncertainty).

Pure Python on the report dict that `evaluate` builds, so that `runs` can write a report's
.md beside its .json and `evaluate.compare` can format many, without either importing the
other.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["PROTOCOLS", "PROTOCOL_TITLES", "compare_figures_table", "format_mm", "format_percent",
           "format_rho", "report_markdown"]

PROTOCOLS = ("mean_of_samples", "sample_mean", "best_of_k")
PROTOCOL_TITLES = {"mean_of_samples": "mean over K samples (paper)",
                   "sample_mean": "per-joint mean of the samples",
                   "best_of_k": "best of K"}


def format_mm(x) -> str:
    """A report figure in a table: one decimal, '-' when missing."""
    return "-" if x is None else f"{x:.1f}"


def format_percent(x) -> str:
    """A percentage (PCK) in a table: one decimal, '-' when missing."""
    return "-" if x is None else f"{x:.1f}"


def format_rho(x) -> str:
    """A rank correlation in a table: two decimals, '-' when missing or undefined."""
    return "-" if x is None else f"{x:+.2f}"


def report_markdown(report: dict) -> str:
    """Markdown tables of one report: protocols, per action (Table II layout), per joint, and
    (reports that have them) lower / upper body, the visibility split and the uncertainty."""
    title = report.get("name", "evaluation")
    lines = [f"# {title}: split {report.get('split', '?')}", ""]
    meta = [f"frames {report['num_frames']}", f"K = {report['num_samples']}",
            f"seed {report.get('seed', '-')}", f"feet {report.get('feet', '-')}"]
    if report.get("step") is not None:
        meta.append(f"checkpoint step {report['step']}")
    lines += [", ".join(meta) + ". All errors in mm; MPJPE is hip-centred; BA-MPJPE is "
              "PA-MPJPE after giving the prediction the ground truth's bone lengths.", ""]
    if report.get("note"):
        lines += [f"Note: {report['note']}.", ""]
    if report["num_frames"] == 0:
        return "\n".join(lines + ["No frames with ground truth.", ""])
    has_pck = "pck" in report["protocols"][PROTOCOLS[0]]
    threshold = report["summary"].get("pck_threshold_mm")
    pck_head = f" 3DPCK@{threshold:g} mm (%) |" if has_pck else ""
    lines += ["| protocol | PA-MPJPE | BA-MPJPE | MPJPE |" + pck_head,
              "|---|---|---|---|" + ("---|" if has_pck else "")]
    for p in PROTOCOLS:
        r = report["protocols"][p]
        pck_cell = f" {format_percent(r.get('pck'))} |" if has_pck else ""
        lines.append(f"| {PROTOCOL_TITLES[p]} | {format_mm(r['pa_mpjpe_mm'])} | "
                     f"{format_mm(r.get('ba_mpjpe_mm'))} | {format_mm(r['mpjpe_mm'])} |" + pck_cell)
    lines += ["", f"Mean per-joint spread of the samples: "
                  f"{format_mm(report['summary']['spread_mm'])} mm", ""]
    if has_pck:
        lines += [f"3DPCK: % of joints within {threshold:g} mm after the PA-MPJPE alignment "
                  f"(MPI-INF-3DHP); its AUC over 0-150 mm in 5 mm steps: "
                  f"{format_percent(report['summary'].get('pck_auc'))} %.", ""]
    acts = report["per_action"]
    lines += ["## PA-MPJPE per action (mean over K samples)", "",
              "| " + " | ".join(list(acts) + ["all"]) + " |",
              "|" + "---|" * (len(acts) + 1),
              "| " + " | ".join([format_mm(a["pa_mpjpe_mm"]) for a in acts.values()]
                                + [format_mm(report["summary"]["pa_mpjpe_mm"])]) + " |", ""]
    lines += ["## Per joint (mean over K samples)", "",
              "| joint | PA-MPJPE | BA-MPJPE | MPJPE | spread |" + (" PCK |" if has_pck else ""),
              "|---|---|---|---|---|" + ("---|" if has_pck else "")]
    for j, r in report["per_joint"].items():
        lines.append(f"| {j} | {format_mm(r['pa_mpjpe_mm'])} | {format_mm(r.get('ba_mpjpe_mm'))} | "
                     f"{format_mm(r['mpjpe_mm'])} | {format_mm(r['spread_mm'])} |"
                     + (f" {format_percent(r.get('pck'))} |" if has_pck else ""))
    lines += _body_parts_lines(report.get("body_parts"))
    lines += _visibility_lines(report.get("visibility"))
    lines += _uncertainty_lines(report.get("uncertainty"))
    return "\n".join(lines) + "\n"


def _body_parts_lines(parts: dict | None) -> list[str]:
    if not parts:
        return []
    lines = ["", "## Lower and upper body", "",
             "Per-joint errors after the whole-body alignment, averaged over the part's joints "
             "(the part is not aligned on its own). Lower body: the Mo2Cap2 joints of the 9 SMPL "
             "joints the reweight head blends.", "",
             "| part | joints | PA-MPJPE (a) | PA-MPJPE (b) | PA-MPJPE (c) | BA-MPJPE (a) | "
             "MPJPE (a) | spread | PCK (a) |", "|---|---|---|---|---|---|---|---|---|"]
    for part, r in parts.items():
        prot = r.get("protocols", {})
        cells = [part, ", ".join(r.get("joints", []))]
        cells += [format_mm(prot.get(p, {}).get("pa_mpjpe_mm")) for p in PROTOCOLS]
        cells += [format_mm(r.get("ba_mpjpe_mm")), format_mm(r.get("mpjpe_mm")),
                  format_mm(r.get("spread_mm")), format_percent(r.get("pck"))]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _visibility_lines(vis: dict | None) -> list[str]:
    if not vis:
        return []
    lines = ["", "## Per joint by visibility (mean over K samples)", ""]
    if not vis.get("recorded"):
        return lines + [f"Not split: {vis.get('note', 'visibility not recorded')}."]
    overall = vis.get("all_joints", {})
    lines += ["Visible: not hidden behind another body part in that frame. Counts are frames "
              "(all joints: joint-frames).", "",
              "| joint | visible frames | PA visible | MPJPE visible | hidden frames | PA hidden "
              "| MPJPE hidden |", "|---|---|---|---|---|---|---|"]
    for j, r in vis.get("per_joint", {}).items():
        v, h = r["visible"], r["hidden"]
        lines.append(f"| {j} | {v['count']} | {format_mm(v['pa_mpjpe_mm'])} | "
                     f"{format_mm(v.get('mpjpe_mm'))} | {h['count']} | "
                     f"{format_mm(h['pa_mpjpe_mm'])} | {format_mm(h.get('mpjpe_mm'))} |")
    v, h = overall.get("visible", {}), overall.get("hidden", {})
    lines.append(f"| all joints | {v.get('count', 0)} | {format_mm(v.get('pa_mpjpe_mm'))} | - | "
                 f"{h.get('count', 0)} | {format_mm(h.get('pa_mpjpe_mm'))} | - |")
    return lines


def _uncertainty_lines(unc: dict | None) -> list[str]:
    if not unc:
        return []
    lines = ["", "## Does the samples' spread predict the error?", ""]
    if unc.get("note"):
        return lines + [f"Not measured: {unc['note']}."]
    tenths = unc.get("tenths") or {}
    count = tenths.get("count", 0)
    lines += ["Spearman rank correlation between the per-frame spread (mean over joints) and the "
              f"per-frame PA-MPJPE (a): {format_rho(unc.get('spearman_frame'))}.", "",
              f"PA-MPJPE (a) of the most certain tenth of frames (smallest spread, "
              f"{count} frame{'' if count == 1 else 's'}): {format_mm(tenths.get('certain_pa_mpjpe_mm'))} "
              f"mm; of the least certain tenth: {format_mm(tenths.get('uncertain_pa_mpjpe_mm'))} mm.",
              "", "Per joint (joint spread vs joint PA error):", "",
              "| " + " | ".join(unc.get("spearman_per_joint", {})) + " |",
              "|" + "---|" * len(unc.get("spearman_per_joint", {})),
              "| " + " | ".join(format_rho(v) for v in unc.get("spearman_per_joint", {}).values())
              + " |"]
    return lines


def compare_figures_table(reports: Sequence[dict]) -> str:
    """`evaluate.compare`'s second table: lower / upper body, PCK, visibility and uncertainty
    per run; empty when no report has them (reports written before these figures existed)."""
    if not any("body_parts" in r for r in reports):
        return ""
    head = ["run", "PA lower (a)", "PA upper (a)", "PCK (a)", "PCK AUC", "PA visible",
            "PA hidden", "rho(spread, PA)", "PA certain 10%", "PA uncertain 10%"]
    lines = ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    thresholds = set()
    for r in reports:
        parts = r.get("body_parts") or {}
        summary = r.get("summary") or {}
        vis = (r.get("visibility") or {}).get("all_joints") or {}
        unc = r.get("uncertainty") or {}
        tenths = unc.get("tenths") or {}
        if summary.get("pck_threshold_mm") is not None:
            thresholds.add(summary["pck_threshold_mm"])
        row = [str(r.get("name", "?")),
               format_mm((parts.get("lower") or {}).get("pa_mpjpe_mm")),
               format_mm((parts.get("upper") or {}).get("pa_mpjpe_mm")),
               format_percent(summary.get("pck")), format_percent(summary.get("pck_auc")),
               format_mm((vis.get("visible") or {}).get("pa_mpjpe_mm")),
               format_mm((vis.get("hidden") or {}).get("pa_mpjpe_mm")),
               format_rho(unc.get("spearman_frame")),
               format_mm(tenths.get("certain_pa_mpjpe_mm")),
               format_mm(tenths.get("uncertain_pa_mpjpe_mm"))]
        lines.append("| " + " | ".join(row) + " |")
    at = ", ".join(f"{t:g}" for t in sorted(thresholds)) or "?"
    note = ("\nLower body: the 8 Mo2Cap2 joints of the 9 blended SMPL joints (hips, knees, ankles, "
            "feet); upper: the other 7; both after the whole-body alignment. PCK: % of joints "
            f"within {at} mm after that alignment; AUC over 0-150 mm. Visible / hidden: '-' where "
            "the dataset records no visibility. rho: Spearman rank correlation of the per-frame "
            "spread and PA-MPJPE ('-' for K = 1); certain / uncertain 10%: the frames of smallest "
            "/ largest spread. mm, PCK in %.\n")
    return "\n".join(lines) + "\n" + note
