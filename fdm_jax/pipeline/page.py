"""The results page of a scale, generated from its results.json alone (`render`): no number is typed by hand.

Laid out like a paper's experiments section: a summary against the paper, the setup with the protocol's
seeds, the deviations from the paper, model cards, prediction, the predictability floor, navigation with
the paper's settings and with the tuned ones, then the differences that are ties or go against us. Every
difference is paired (the same windows or tiles for both methods) with a 95 % bootstrap interval, and one
whose interval holds 0 is written as a tie.
"""

from __future__ import annotations

from fdm_jax import paper
from fdm_jax.eval.metrics import interval_excludes_zero
from fdm_jax.eval.plots import METHOD_LABELS
from fdm_jax.robots.platforms import PLATFORM_GAITS

WORLDS = ("plane", "2d", "2d3d", "3d")
NAV_WORLDS = ("nav2d", "nav3d")
# results.json is written with sorted keys: the page lays things out in these orders instead.
ROLES = ("training", "validation", "kim_2d", "curve", "reality training", "reality validation", "platform training",
         "platform validation", "tuning tiles", "test sets", "floor", "reporting tiles", "reality test sets",
         "platform test sets")
PLANNER_LABELS = {"fdm": "Ours", "pretrained": "Ours (pretrained)", "kim": "Kim et al. (3D-trained)",
                  "kim_2d": "Kim et al. (2D-trained, paper)", "heuristic": "Heuristic", "oracle": "Oracle"}
PAPER_PLANNER = {"fdm": "fdm", "kim_2d": "kim", "heuristic": "heuristic"}
# What differs from the paper, and why; each has its measured effect in the tables where one exists.
DEVIATIONS = (
    ("Simulator", "MuJoCo C (CPU) or MJX, not IsaacLab"),
    ("Data volume", "the scale's training windows (model cards) against the paper's about 1.2 M"),
    ("Planner settings", "every planner is also run with settings tuned on the tuning tiles (per-step goal term, "
     "replanning rate, fitted threshold); the paper's settings are reported as their own rows, and the paired "
     "difference tuned - paper is in the navigation table"),
    ("Kim et al. for planning", "trained on the 2D world only, population 256, a tenth of the risk weight and a "
     "longer time-out, as the paper; the paper gives no time-out value, this one is in the setup table"),
    ("Wheeled platform", "a skid-steer robot (`wheeled`: four driven wheels, no legs) with the quadruped's height "
     "scan and command ranges, not ANYmal-on-Wheels with a wider scan: the paper widens AoW's scan for its wider "
     "movement range, which a skid-steer driven by the same commands does not have"),
)


def _num(value, digits: int = 2, scale: float = 1.0, sign: bool = False) -> str:
    if value is None:
        return "-"
    return f"{scale * value:{'+' if sign else ''}.{digits}f}"


def _interval(interval, digits: int = 2, scale: float = 1.0, sign: bool = False) -> str:
    if not interval:
        return ""
    return f" [{_num(interval[0], digits, scale, sign)}, {_num(interval[1], digits, scale, sign)}]"


def difference(value, interval, digits: int = 2, scale: float = 1.0, unit: str = "") -> str:
    """'+0.12 [+0.05, +0.20]', with '(tie)' where the interval holds 0."""
    if value is None:
        return "-"
    tie = "" if interval_excludes_zero(interval) else " (tie)"
    return f"{_num(value, digits, scale, True)}{unit}{_interval(interval, digits, scale, True)}{tie}"


def _methods(prediction: dict) -> list[str]:
    present = {m for per_method in prediction["worlds"].values() for m in per_method}
    return [m for m in METHOD_LABELS if m in present]


def summary_table(results: dict) -> list[str]:
    pred, nav = results["prediction"], results["navigation"]
    lines = ["| Measure | World | Ours | Paper (ours) | Ours vs constant velocity | Ours vs Kim et al. |",
             "|---|---|---|---|---|---|"]
    for world in WORLDS:
        m = pred["worlds"].get(world, {}).get("fdm")
        if m is None:
            continue
        paired = pred["paired"][world]
        cv, kim = paired.get("fdm_vs_const_vel"), paired.get("fdm_vs_kim")
        lines.append(f"| final error (m) | {world} | {_num(m['final_error_mean'])}{_interval(m['final_error_mean_ci95'])} "
                     f"| {paper.final_error(world, 'fdm')} | "
                     f"{'-' if cv is None else difference(cv['relative_difference'], cv['relative_difference_ci95'], 0, 100, ' %')} | "
                     f"{'-' if kim is None else difference(kim['relative_difference'], kim['relative_difference_ci95'], 0, 100, ' %')} |")
    for world in WORLDS[1:]:
        m = pred["worlds"].get(world, {}).get("fdm")
        if m is None:
            continue
        kim = pred["paired"][world].get("fdm_vs_kim")
        lines.append(f"| failure F1 at 0.5 | {world} | {_num(m['f1'])}{_interval(m['f1_ci95'])} | "
                     f"{paper.f1(world, 'fdm')} | - | "
                     f"{'-' if kim is None else difference(kim['f1_difference'], kim['f1_difference_ci95'])} |")
    for world in NAV_WORLDS:
        rows = nav.get(world, {}).get("rows", {})
        if "fdm_tuned" not in rows:
            continue
        r = rows["fdm_tuned"]
        lines.append(f"| planning success (%) | {world} | {_num(r['success_rate'], 1, 100)}"
                     f"{_interval(r['success_ci95'], 1, 100)} | {paper.success(world, 'fdm')} | - | "
                     f"{_nav_vs(nav[world], 'fdm_tuned', 'kim_2d_tuned')} |")
    return lines


def _nav_vs(world_nav: dict, a: str, b: str) -> str:
    d = world_nav.get("paired", {}).get(f"{a}_vs_{b}")
    return "-" if d is None else difference(d["difference"], d["ci95"], 1, 100, " pts")


def setup_section(results: dict) -> list[str]:
    s = results["scale"]
    lines = ["| Role | Seeds | Size |", "|---|---|---|"]
    sizes = {"training": f"{s['train_envs']} envs x {s['train_seconds']:g} s"
                         + (f" per round, {s['rounds']} rounds" if s["rounds"] else ""),
             "validation": f"{s['val_envs']} envs x {s['val_seconds']:g} s (training world)",
             "kim_2d": f"{s['kim_2d_envs']} envs x {s['kim_2d_seconds']:g} s (2D world)",
             "curve": (f"{s['curve']['envs']} envs x {s['curve']['seconds']:g} s (training world)"
                       if s["curve"]["windows"] else "unused at this scale"),
             "tuning tiles": f"{s['navigation']['episodes']} episodes per set",
             "test sets": f"{s['test_envs']} envs x {s['test_seconds']:g} s per world ({', '.join(WORLDS)})",
             "floor": f"{s['floor_envs']} envs per world, windows from {', '.join(f'{t:g}' for t in s['floor_starts_s'])} s",
             "reporting tiles": f"{s['navigation']['episodes']} episodes per set"}
    r = s["reality"]
    families = ", ".join("+".join(f) for f in r["families"])
    for role, envs in (("reality training", r["envs"]), ("reality validation", r["val_envs"]),
                       ("reality test sets", r["test_envs"])):
        sizes[role] = f"{envs} envs x {r['seconds']:g} s per family ({families}), safe windows only"
    pa = s["platform_awareness"]
    for role, envs in (("platform training", pa["envs"]), ("platform validation", pa["val_envs"]),
                       ("platform test sets", pa["test_envs"])):
        sizes[role] = (f"{envs} envs x {pa['seconds']:g} s per platform ({', '.join(pa['platforms'])})"
                       + (" and test world" if role == "platform test sets" else ", training world"))
    for role in ROLES:
        seeds = results["seeds"].get(role)
        if not seeds:
            continue
        lines.append(f"| {role} | {', '.join(map(str, seeds))} | {sizes.get(role, '')} |")
    nav = s["navigation"]
    lines += ["", f"Learning-rate factors (times each family's default, the same for ours and Kim et al.): "
                  f"{', '.join(f'{f:g}' for f in s['lr_factors'])}; {s['epochs']} epochs"
                  + (" per round" if s["rounds"] else "") + f", batch {s['batch_size']} (ours). Planner grid: "
                  + ", ".join(f"path weight {g['path_weight']:g} at {50 // g['replan_ticks']:g} Hz, "
                              f"{'fitted' if g['threshold'] == 'fitted' else '0.5'} threshold" for g in nav["grid"])
                  + f". Episodes time out after {nav['timeout_s']:g} s ({nav['kim_2d_timeout_s']:g} s for the "
                  "2D-trained Kim et al.)."]
    return lines


def model_cards(results: dict) -> list[str]:
    lines = ["| Model | Training windows | Optimiser steps (batch) | Best epoch | Learning rate | Fitted threshold "
             "| Chosen from (validation loss) |", "|---|---|---|---|---|---|---|"]
    for method, c in results["models"].items():
        chosen = ", ".join(f"lr {_lr_of(run, results)}: {loss:.3f}" for run, loss in c.get("selected_from", {}).items())
        lines.append(f"| {PLANNER_LABELS.get(method, METHOD_LABELS.get(method, method))} | {c['train_windows']:,} | "
                     f"{c['steps']:,} ({c['batch_size']}) | {c['epoch']} | {c['learning_rate']:g} | "
                     f"{_num(c['failure_threshold'])} | {chosen or '-'} |")
    return lines


def _lr_of(run: str, results: dict) -> str:
    return run.rsplit("_lr", 1)[-1]


def prediction_section(results: dict) -> list[str]:
    pred = results["prediction"]
    methods = _methods(pred)
    lines = ["Final-step (5 s) position error, mean [95 % interval], over all windows and over those that do not "
             "fail; failure F1 at the paper's 0.5 and at each run's validation-fitted threshold. Intervals "
             "resample whole envs.", "",
             "| World | Method | Final error (m) | Not failing (m) | F1 at 0.5 | F1 fitted | Paper error (m) |",
             "|---|---|---|---|---|---|---|"]
    for world in WORLDS:
        per_method = pred["worlds"][world]
        for i, method in enumerate(m for m in methods if m in per_method):
            m = per_method[method]
            f1 = "-" if method == "const_vel" else f"{_num(m['f1'])}{_interval(m['f1_ci95'])}"
            fitted = m.get("fitted")
            f1_fit = "-" if not fitted else f"{_num(fitted['f1'])}{_interval(fitted['f1_ci95'])}"
            lines.append(f"| {world if i == 0 else ''} | {METHOD_LABELS[method]} | {_num(m['final_error_mean'])}"
                         f"{_interval(m['final_error_mean_ci95'])} | {_num(m['split']['not_failing']['mean'])} | "
                         f"{f1} | {f1_fit} | {paper.final_error(world, method)} |")
    lines += ["", "Paired differences (A - B on the same windows):", "",
              "| World | A vs B | Error (m) | Relative (%) | Not failing (m) | F1 |", "|---|---|---|---|---|---|"]
    for world in WORLDS:
        for i, (name, d) in enumerate(pred["paired"][world].items()):
            a, b = name.split("_vs_")
            lines.append(f"| {world if i == 0 else ''} | {METHOD_LABELS[a]} vs {METHOD_LABELS[b]} | "
                         f"{difference(d['error_difference_m'], d['error_difference_ci95'])} | "
                         f"{difference(d['relative_difference'], d['relative_difference_ci95'], 1, 100)} | "
                         f"{_not_failing_and_f1(d)} |")
    return lines


def _not_failing_and_f1(d: dict) -> str:
    """The non-failing error and F1 cells of a `metrics.paired_difference` row."""
    nf = d["not_failing"]
    return (f"{difference(nf['error_difference_m'], nf['error_difference_ci95'])} | "
            f"{difference(d['f1_difference'], d['f1_difference_ci95'])}")


def studies_section(results: dict) -> list[str]:
    studies = results.get("studies") or {}
    if not studies:
        return ["No studies at this scale."]
    lines = ["Each change to ours' recipe, trained on the same data at ours' learning rate and epochs, against ours "
             "on the validation set (never the test sets): study - ours, paired over the same windows, whole envs "
             "resampled.", "",
             "| Study | Changes | Windows, steps | Final error (m) | Not failing (m) | F1 |", "|---|---|---|---|---|---|"]
    for name, st in studies.items():
        d = st["vs_ours"]
        changes = "; ".join(f"{k} = {v}" for k, v in st["changes"])
        lines.append(f"| {name} | {changes} | {st['model']['train_windows']:,}, {st['model']['steps']:,} | "
                     f"{difference(d['error_difference_m'], d['error_difference_ci95'])} | {_not_failing_and_f1(d)} |")
    return lines


def curve_section(results: dict) -> list[str]:
    curve = results.get("curve") or {}
    if not curve.get("points"):
        return ["No learning curve at this scale."]
    worlds = [w for w in WORLDS if w in results["prediction"]["worlds"]]
    floor = next(iter(results["floor"].values()), {})
    lines = [f"Ours trained on growing subsets (whole envs) of one random-command collection, each point for "
             f"{curve['epochs']} epochs at batch {curve['batch_size']} and ours' selected learning rate, its best "
             "validation checkpoint scored on the test sets: final error (m) [95 %], with the non-failing "
             "windows' error in parentheses.", "",
             "| Training windows | Optimiser steps | " + " | ".join(worlds) + " |", "|---|---|" + "---|" * len(worlds)]
    for windows in sorted(curve["points"], key=int):
        point = curve["points"][windows]
        cells = [f"{_num(point['worlds'][w]['final_error_mean'])}{_interval(point['worlds'][w]['final_error_mean_ci95'])}"
                 f" ({_num(point['worlds'][w]['not_failing_mean'])})" for w in worlds]
        lines.append(f"| {point['model']['train_windows']:,} | {point['model']['steps']:,} | " + " | ".join(cells) + " |")
    const_vel = [_num(results["prediction"]["worlds"][w]["const_vel"]["final_error_mean"]) for w in worlds]
    lines.append("| constant velocity | - | " + " | ".join(const_vel) + " |")
    if floor:
        lines.append("| floor (non-failing windows) | - | "
                     + " | ".join(_num(floor[w]["twin_distance_mean_m"], 3) for w in worlds) + " |")
    lines += ["", "![training and validation losses of the curve's points](curve_losses.png)"]
    return lines


def floor_section(results: dict) -> list[str]:
    lines = ["Twins share the full simulator and controller state at each window's start; one is pushed by the "
             "stated base velocity and both walk 5 s under the same commands. Over the windows where neither "
             "fails: the twins' final distance (the floor), and each model's final error on exactly those "
             "windows, with its ratio to the floor.", "",
             "| Push (m/s) | World | Windows | Twin distance mean / median (m) | Failure labels disagree (%) | "
             "Ours (m, x floor) | Pretrained (m, x floor) | Constant velocity (m) |", "|---|---|---|---|---|---|---|---|"]
    for push, worlds in results["floor"].items():
        for world in WORLDS:
            f = worlds[world]
            def model(name):
                m = f["models"].get(name)
                return "-" if m is None else (f"{_num(m['final_error_mean_m'])}"
                                              f"{_interval(m['final_error_mean_ci95'])} ({_num(m['ratio_to_floor'], 1)}x)")
            lines.append(f"| {push} | {world} | {f['windows_neither_fails']} | {_num(f['twin_distance_mean_m'], 3)}"
                         f"{_interval(f['twin_distance_mean_ci95'], 3)} / {_num(f['twin_distance_median_m'], 3)} | "
                         f"{_num(f['failure_disagreement'], 1, 100)}"
                         f"{_interval(f['failure_disagreement_ci95'], 1, 100)} | {model('fdm')} | "
                         f"{model('pretrained')} | {_num(f['models']['const_vel']['final_error_mean_m'])} |")
    return lines


def _epochs(n: int) -> str:
    return f"{n} epoch{'' if n == 1 else 's'}"


def reality_section(results: dict) -> list[str]:
    reality = results.get("reality") or {}
    if not reality:
        return ["No reality families at this scale."]
    rc = results["scale"]["reality"]
    paper_reduction = ", ".join(f"{place} -{100 * r:.1f} %" for place, r in paper.FINE_TUNE_ERROR_REDUCTION.items())
    lines = [f"Each family's \"real\" data: safe-only collections of the training world with physics or sensing the "
             f"training simulator lacks. Fine-tuned: ours from its best weights, real windows mixed with "
             f"{rc['mix_ratio']:g} times as many of its own training windows, {_epochs(rc['finetune_epochs'])} at a "
             f"constant rate; real only: ours' architecture on the real windows alone for "
             f"{_epochs(rc['real_only_epochs'])}; each at the rate with the lowest real validation loss. Scored once on the family's real test "
             "set: final error (m) [95 %], and the paired differences (m, and relative). The paper's fine-tuning on "
             f"real logs: {paper_reduction} of the mean position error.", "",
             "| Family | Real windows (train / val / test) | Sim only | Fine-tuned | Real only | Constant velocity | "
             "Fine-tuned - sim only | relative | Real only - sim only | Fine-tuned - real only |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in reality.items():
        m, d = r["real"]["methods"], r["real"]["paired"]

        def err(method):
            return f"{_num(m[method]['final_error_mean'])}{_interval(m[method]['final_error_mean_ci95'])}"

        ft = d["finetuned_vs_sim_only"]
        w = r["windows"]
        lines.append(f"| {name} | {w['train']:,} / {w['val']:,} / {w['test']:,} | {err('sim_only')} | {err('finetuned')} | "
                     f"{err('real_only')} | {err('const_vel')} | "
                     f"{difference(ft['error_difference_m'], ft['error_difference_ci95'])} | "
                     f"{difference(ft['relative_difference'], ft['relative_difference_ci95'], 1, 100, ' %')} | "
                     f"{difference(d['real_only_vs_sim_only']['error_difference_m'], d['real_only_vs_sim_only']['error_difference_ci95'])} | "
                     f"{difference(d['finetuned_vs_real_only']['error_difference_m'], d['finetuned_vs_real_only']['error_difference_ci95'])} |")
    lines += ["", "What fine-tuning forgot: the fine-tuned model - ours on the simulated test sets, final error (m) and "
              "F1 (each at its threshold fitted on the simulated validation set, else 0.5), paired.", "",
              "| Family | " + " | ".join(WORLDS) + " |", "|---|" + "---|" * len(WORLDS)]
    for name, r in reality.items():
        cells = []
        for world in WORLDS:
            d = r["forgetting"][world]["paired"]["finetuned_vs_sim_only"]
            cells.append(f"{difference(d['error_difference_m'], d['error_difference_ci95'])}; F1 "
                         f"{difference(d['f1_difference'], d['f1_difference_ci95'])}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "| Family | Fine-tuned: rate, windows, steps | Real only: rate, windows, steps |", "|---|---|---|"]
    for name, r in reality.items():
        cards = [f"{_num(r['models'][k]['learning_rate'], 5)}, {r['models'][k]['train_windows']:,}, "
                 f"{r['models'][k]['steps']:,}" for k in ("finetuned", "real_only")]
        lines.append(f"| {name} | " + " | ".join(cards) + " |")
    return lines


def _probe(entry: dict, model: str, key: str) -> str:
    return _num(entry["models"][model][key]) if model in entry["models"] else "-"


# The probe table's rows: (label, probe, the simulated figure, the models' figure).
PROBE_ROWS = (("sideways, lateral travel (m)", "sideways", "lateral_m", "lateral_m"),
              ("stairs, forward travel (m)", "stairs", "forward_m", "forward_m"),
              ("stairs, failure", "stairs", "failed", "failure_prob"))


def _platform_cell(methods: dict, method: str, platform: str) -> str:
    """Final error [95 %] and F1 at the fitted threshold of `method` on `platform`'s windows ('-' where the
    model cannot read them), in bold for the platform's own model."""
    m = methods.get(method)
    if m is None:
        return "-"
    text = f"{_num(m['final_error_mean'])}{_interval(m['final_error_mean_ci95'])}"
    if method != "const_vel":
        text += f"; F1 {_num(m.get('fitted', m)['f1'])}"
    return f"**{text}**" if method == platform else text


def platforms_section(results: dict) -> list[str]:
    plat = results.get("platforms") or {}
    if not plat:
        return ["No platforms stage at this scale."]
    pc = results["scale"]["platform_awareness"]
    names = list(pc["platforms"])
    lines = [f"One model per platform, each trained on the same collections (the same worlds, spawns and commands; "
             f"{pc['envs']} envs x {pc['seconds']:g} s of the training world) for {_epochs(pc['epochs'])} at batch "
             f"{pc['batch_size']} and ours' selected rate. Every model on every platform's test windows: final "
             "error (m) [95 %] and F1 (at each model's threshold fitted on its own platform's validation set); "
             "the platform's own model is in bold, and the last column pairs it against each other model on the "
             "same windows. A model reads only the windows of robots with its joints ('-': a quadruped's model "
             "cannot read the wheeled robot's proprioception).", "",
             "| World | Windows of | Windows | " + " | ".join(f"{n}'s model" for n in names)
             + " | Constant velocity | Own model - other (m) |", "|---|---|---|" + "---|" * (len(names) + 2)]
    for world in WORLDS:
        for platform in names:
            r = plat["worlds"][world][platform]
            own = "; ".join(f"vs {b.split('_vs_')[1]}: {difference(d['error_difference_m'], d['error_difference_ci95'])}"
                            for b, d in r["paired"].items())
            lines.append(f"| {world} | {platform} | {r['windows']:,} | "
                         + " | ".join(_platform_cell(r["methods"], n, platform) for n in names)
                         + f" | {_platform_cell(r['methods'], 'const_vel', platform)} | {own} |")
    probes = plat["probes"]
    lines += ["", f"The same commands on the same terrain for every platform ({pc['probe_envs']} robots each, after 1 s "
              "of history): after 5 s of a pure sideways command (0.4 m/s) on flat ground, the lateral travel (m) "
              f"each robot made and each model predicts; walking at 0.5 m/s into a {pc['stair_rise']:g} m stair "
              "flight, the forward travel (m) and the share of robots that failed, with each model's prediction "
              "(failure: the highest step probability, mean over robots).", "",
              "| Probe | Robot | Simulated | " + " | ".join(f"{n}'s model" for n in names) + " |",
              "|---|---|---|" + "---|" * len(names)]
    for label, probe, actual, predicted in PROBE_ROWS:
        for platform in names:
            e = probes[probe][platform]
            lines.append(f"| {label} | {platform} | {_num(e['actual'][actual])} | "
                         + " | ".join(_probe(e, n, predicted) for n in names) + " |")
    nav = plat.get("navigation")
    if nav:
        lines += ["", f"Each robot planning with its own model on the {nav['world']} reporting tiles (the paper's settings, "
                  "the same tiles and goals for every robot): success [95 %], failures and time-outs; paired "
                  "differences of success over the same tiles.", "",
                  "| Robot | Episodes | Success (%) | Failures (%) | Time-outs (%) |", "|---|---|---|---|---|"]
        for name in names:
            r = nav["rows"][name]
            lines.append(f"| {name} | {r['episodes']} | {_num(r['success_rate'], 1, 100)}{_interval(r['success_ci95'], 1, 100)} | "
                         f"{_num(r['failure_rate'], 1, 100)} | {_num(r['timeout_rate'], 1, 100)} |")
        lines += [""] + [f"- {pair.replace('_vs_', ' - ')}: success {difference(d['difference'], d['ci95'], 1, 100, ' points')}"
                         for pair, d in nav["paired"].items()]
    lines += ["", "| Model | Windows, steps | Failure threshold |", "|---|---|---|"]
    for name in names:
        m = plat["models"][name]
        lines.append(f"| {name} | {m['train_windows']:,}, {m['steps']:,} | {_num(m['failure_threshold'])} |")
    lines += ["", "![each platform's simulated paths and the models' predictions for the probes](platform_probes.png)"]
    return lines


def _nav_rows(nav: dict, suffix: str) -> list[str]:
    lines = ["| World | Planner | Settings | Success (%) [95 %] | Failed (%) | Timed out (%) | Paper (%) |",
             "|---|---|---|---|---|---|---|"]
    for world in NAV_WORLDS:
        for name, r in nav.get(world, {}).get("rows", {}).items():
            if not (name.endswith(suffix) or (name == "oracle" and suffix == "_tuned")):
                continue
            planner = r["planner"]
            paper_value = paper.success(world, PAPER_PLANNER[planner]) if planner in PAPER_PLANNER else "-"
            lines.append(f"| {world} | {PLANNER_LABELS[planner]} | {r['settings']} | {_num(r['success_rate'], 1, 100)}"
                         f"{_interval(r['success_ci95'], 1, 100)} | {_num(r['failure_rate'], 1, 100)} | "
                         f"{_num(r['timeout_rate'], 1, 100)} | {paper_value} |")
    return lines


def navigation_section(results: dict) -> list[str]:
    nav = results["navigation"]
    lines = ["Success over the reporting tile sets (one episode per tile); intervals: Wilson over episodes. "
             "Settings `wW_rR_T`: per-step goal weight W (0: the paper's terminal-only goal term), R control "
             "ticks (20 ms) between plans, threshold T (paper: 0.5; fitted: the run's validation-fitted one).", "",
             "### With the paper's settings", "", *_nav_rows(nav, "_paper"), "",
             "### With each planner's settings tuned on the tuning tiles", "", *_nav_rows(nav, "_tuned"), "",
             "### Paired differences (success, points; the same tiles)", "",
             "| World | A vs B | Success A - B | Tiles better for A / B | Failed A - B |", "|---|---|---|---|---|"]
    for world in NAV_WORLDS:
        for name, d in nav.get(world, {}).get("paired", {}).items():
            a, b = name.split("_vs_")
            lines.append(f"| {world} | {a} vs {b} | {difference(d['difference'], d['ci95'], 1, 100)} | "
                         f"{d['wins']} / {d['losses']} | {difference(d['failure_difference'], d['failure_ci95'], 1, 100)} |")
    lines += ["", "Tuning (success on the tuning tiles per setting; the chosen one in bold):", "",
              "| World | Planner | " + " | ".join(g_name(g) for g in results["scale"]["navigation"]["grid"]) + " |",
              "|---|---|" + "---|" * len(results["scale"]["navigation"]["grid"])]
    for world in NAV_WORLDS:
        for planner, t in results["tuning"][world].items():
            cells = []
            for g in results["scale"]["navigation"]["grid"]:
                s = t["pooled"].get(g_name(g))
                text = "-" if s is None else _num(s["success_rate"], 1, 100)
                cells.append(f"**{text}**" if g_name(g) == t["chosen"] else text)
            lines.append(f"| {world} | {PLANNER_LABELS[planner]} | " + " | ".join(cells) + " |")
    return lines


def g_name(g: dict) -> str:
    return f"w{g['path_weight']:g}_r{g['replan_ticks']}_{g['threshold']}"


def _plain(value, interval, digits: int = 2, scale: float = 1.0) -> str:
    return f"{_num(value, digits, scale, True)}{_interval(interval, digits, scale, True)}"


def not_established(results: dict) -> list[str]:
    """Every paired difference of ours (trained here or pretrained) that is a tie or favours the other."""
    lines = []
    for world in WORLDS:
        for name, d in results["prediction"]["paired"][world].items():
            a, b = name.split("_vs_")
            if a not in ("fdm", "pretrained"):
                continue
            interval = d["error_difference_ci95"]
            if not interval_excludes_zero(interval):
                lines.append(f"- {world}: {METHOD_LABELS[a]} vs {METHOD_LABELS[b]}, final error: a tie "
                             f"({_plain(d['error_difference_m'], interval)} m).")
            elif interval[0] > 0:
                lines.append(f"- {world}: {METHOD_LABELS[a]} has a larger final error than {METHOD_LABELS[b]} "
                             f"({_plain(d['error_difference_m'], interval)} m).")
    for world in NAV_WORLDS:
        for name, d in results["navigation"].get(world, {}).get("paired", {}).items():
            if not interval_excludes_zero(d["ci95"]):
                lines.append(f"- {world}: {name.replace('_vs_', ' vs ')}, success: a tie "
                             f"({_plain(d['difference'], d['ci95'], 1, 100)} points).")
            elif d["ci95"][1] < 0:
                lines.append(f"- {world}: {name.replace('_vs_', ' vs ')}, success: lower "
                             f"({_plain(d['difference'], d['ci95'], 1, 100)} points).")
    return lines or ["- none"]


def render(results: dict) -> str:
    """The page (markdown) of one scale's results.json content."""
    name, platform = results["scale"]["name"], results["scale"]["platform"]
    dirty = (["", "**Some stages ran from a checkout with uncommitted changes (`+dirty` above): these results do "
              "not name the exact code that made them.**"] if results["dirty"] else [])
    parts = [
        f"# Results at {name} scale",
        "",
        f"Generated by `python -m fdm_jax reproduce --scale {name}` from `results.json` beside this page; code at "
        f"commit(s) {', '.join(results['commits'])}. Platform: `{platform}` ({PLATFORM_GAITS[platform]}).",
        *dirty,
        "",
        "## Summary against the paper",
        "",
        "Differences are paired, with 95 % intervals; '(tie)' where the interval holds 0.",
        "",
        *summary_table(results),
        "",
        "## Setup",
        "",
        "Every choice (learning rate, checkpoint, failure threshold, planner settings) is made on the validation "
        "set or the tuning tiles; the test sets, the floor's worlds and the reporting tiles are scored once per "
        "method, in the last stage. The pretrained model was trained and selected on seeds below 10,000.",
        "",
        *setup_section(results),
        "",
        "## Deviations from the paper",
        "",
        f"- **Robot and gait**: our MuJoCo robot `{platform}`, moving with {PLATFORM_GAITS[platform]}, not ANYmal "
        "with the paper's perceptive policy, which is not available in MuJoCo.",
        *[f"- **{what}**: {why}." for what, why in DEVIATIONS],
        "",
        "## Model cards",
        "",
        "What each evaluated checkpoint (the best on validation) trained on: its epoch's training windows and the "
        "optimiser steps up to it.",
        "",
        *model_cards(results),
        "",
        "## Prediction",
        "",
        *prediction_section(results),
        "",
        "## What limits the model (validation set)",
        "",
        *studies_section(results),
        "",
        "## Learning curve",
        "",
        *curve_section(results),
        "",
        "## Predictability floor",
        "",
        *floor_section(results),
        "",
        "## Navigation",
        "",
        *navigation_section(results),
        "",
        "## Platform awareness",
        "",
        *platforms_section(results),
        "",
        "## Reality gap",
        "",
        *reality_section(results),
        "",
        "## Not established here",
        "",
        "Paired differences that are ties or go against ours:",
        "",
        *not_established(results),
        "",
        "## Regenerate",
        "",
        f"`python -m fdm_jax reproduce --scale {name} --out OUT` reruns every stage not yet complete in OUT and "
        f"writes this page as OUT/README.md; `--publish results/{name}` copies it and results.json here.",
        "",
    ]
    return "\n".join(parts)


def summary_lines(results: dict) -> str:
    """The summary table, for the end-of-command screen."""
    return "\n".join(summary_table(results))
