"""Generate the results pages from ``results/``: nothing in them is copied by hand.

    .venv/bin/python scripts/docs_results.py          # rewrite docs/results.md and the README's table
    .venv/bin/python scripts/docs_results.py --check  # exit 1 if either is out of date (the docs test)

``docs/results.md`` gets every Markdown table under ``results/`` and, for every JSON, the
command, revision and seed that wrote it. The README's table (between its ``results``
markers) is ``results/primitives_table.md``'s pooled rows (:func:`readme_rows`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results:begin (scripts/docs_results.py) -->", "<!-- results:end -->"
TABLES = {
    "primitives_table.md": "The competence ladder: primitive success per rung",
    "perception_table.md": "What the perception sees: errors per coordinate",
    "perception_table_ensemble.md": "What the perception sees with the controller ensemble: errors per coordinate",
    "perception_table_trained.md": "What the perception sees with the ensemble of controllers trained on its "
    "estimates: errors per coordinate",
    "perception_table_sharp.md": "What stage 4's perception (128x128 frames, the point loss) sees: errors per "
    "coordinate",
    "perception_table_relabel.md": "What stage 5's perception (relabelled targets) sees: errors per coordinate",
    "perception_table_release.md": "What stage 6's perception (the release point) sees: errors per coordinate",
    "second_look_probe.md": "Where the target's depth error comes from: each step of the perception",
    "ceiling_failures_sharp.md": "Stage 4's failed trials against the oracle's on the same trials",
    "ceiling_failures_relabel.md": "Stage 5's failed trials against the oracle's on the same trials",
    "ceiling_failures_release.md": "Stage 6's failed trials against the release-point oracle's on the same trials",
    "perception_pilots.md": "The perception's pilots (validation textures)",
    "controller_pilots.md": "Controllers on the true positions and on the perception's estimates (validation textures)",
    "goal_pilots.md": "The push goal, held from the first frame: pilots by bin and container (validation textures)",
    "one_shot_compound.md": "The paper's Tables 1 and 2 on our benchmark: one-shot composition and the sliding window",
    "told_compound.md": "Compound tasks, told each primitive's task: composition's upper bound (not one-shot)",
    "rerun_check_verifier.md": "The verifier body's validation rows rerun with the episode constants and the "
    "stacked ensemble, trial by trial",
    "told_compound_verifier.md": "The same upper bound with the verifier body (`perception_verifier.pt`, pushes "
    "--push-margin 3) on the same tasks rendered at 128x128",
    "segmentation_resized.md": "Render once and resize: the phase predictors on 64x64 renders and on 128x128 "
    "renders area-resized",
    "superseded_perception_goal_map.md": "The first stage 3 (the goal map for every push): its rows, replaced by the "
    "displaced goal",
    "superseded_perception_refine.md": "Stage 2 of the perception (perception_refine.pt): its rows, replaced by stage 3",
    "offset_curve.md": "How precise must perception be? The controller against a constant offset",
    "offset_curve_release.md": "The release-point controller against a constant offset",
    "push_lead_curve_margin0.md": "A push's receptacle read ahead along the push: stage 7's controllers on the "
    "true positions",
    "push_lead_curve_margin3.md": "The same with the goal moved 3 cm past it",
    "push_lead_curve_margin5.md": "The same with the goal moved 5 cm past it",
    "control_step.md": "The control step",
    "descriptor_tolerance.md": "How precise must a one-shot context be? The body against noise on the descriptor",
    "one_shot_pilots.md": "The one-shot learners' pilots (validation textures)",
    "daml_inner_step.md": "Where DAML's inner step takes the context (validation demos)",
    "wrong_object_scenes.md": "The first pick's wrong object in compound scenes: what the scenes share",
    "identity_probe_validation.md": "Does the perception find the target? First frames of fresh validation scenes",
    "identity_probe_test.md": "Does the perception find the target? First frames of fresh test scenes (final checkpoint)",
    "failures_by_family.md": "Failed pick & place trials by the target's texture family",
    "failures_by_family_sharp.md": "Stage 4's failed pick & place trials by the target's texture family",
    "failures_by_family_relabel.md": "Stage 5's failed pick & place trials by the target's texture family",
    "failures_by_family_release.md": "Stage 6's failed pick & place trials by the target's texture family",
    "identity_probe_pilots.md": "Does the perception find the target and the receptacle? The identity pilots, "
    "2,000 validation scenes",
    "identity_probe_stages.md": "Stages 4 and 5 on 2,000 validation scenes: target and receptacle found",
    "identity_probe_stages_test.md": "Stages 4 and 5 on 2,000 test scenes (final checkpoints)",
    "identity_probe_release.md": "Stage 6 on 2,000 validation scenes: target, receptacle and the bin's release point",
    "identity_probe_release_test.md": "Stage 6 on 2,000 test scenes (final checkpoint)",
    "slot_probe_release.md": "Stage 6's slot head on validation bins that already hold objects: what puts a "
    "release on an object",
    "slot_probe_release_train.md": "The same on new scenes of the training textures: the slot head misses as "
    "often there",
    "slot_pilots/pilot_window3.md": "Slot head pilots (validation, not kept): a detached 3x3 window alone, on the "
    "quickstart store's demos",
    "slot_pilots/scenes_window3.md": "The same window on 6,000 fresh bin scenes' first frames",
    "slot_pilots/scenes_look6.md": "A slot look (convs on crops) on the same 6,000 scenes",
    "slot_pilots/scenes_look10.md": "A slot look with a wider crop (half 10) on the same scenes: releases onto an "
    "object halved",
    "drop_probe_oracle_release.md": "A forced drop in each pick (validation): does the release-point oracle go "
    "back for the object?",
    "drop_probe_perception_slot.md": "The same forced drop for stage 7: recoveries, and the estimate after the drop",
    "drop_pilots/drop_probe_oracle_plain.md": "Drop pilots (validation): an oracle from nothing on a quickstart-sized "
    "DART store, no drops",
    "drop_pilots/drop_probe_oracle_drop.md": "The same oracle trained on a store whose picks drop half the time",
    "drop_pilots/drop_probe_perception_drop.md": "Stage 7's perception trained on that store, with one controller "
    "trained on its estimates (not kept)",
    "drop_pilots/drop_probe_slot_drop_controller.md": "Stage 7's perception as it is, with one controller from the "
    "drop-trained oracle trained on its estimates of the drop store",
    "drop_pilots/drop_probe_slot_plain_controller.md": "The same from the oracle trained without drops, on the "
    "plain store: the matched comparison",
    "drop_pilots/drop_probe_perception_closed.md": "Stage 7's perception trained on drops whose fingers close "
    "again (--drop-grip closed), with one controller, as the open-grip body pilot (not kept)",
    "drop_pilots/state_probe_slot.md": "What stage 7's target estimate reads: its shift when only the robot state "
    "changes (validation reach frames)",
    "drop_pilots/state_probe_open.md": "The same for the body pilot trained on open-grip drops",
    "drop_pilots/state_probe_closed.md": "The same for the body pilot trained on closed-grip drops",
    "drop_pilots/state_probe_after_drop_slot.md": "Stage 7 on a validation drop store's frames after a drop: "
    "the same changes, and the estimate's own error",
    "drop_pilots/state_probe_after_drop_open.md": "The same for the body pilot trained on open-grip drops",
    "drop_pilots/state_probe_after_drop_closed.md": "The same for the body pilot trained on closed-grip drops",
    "drop_pilots/drop_probe_perception_table.md": "The closed-grip body pilot with --table-state 0.5 (another "
    "frame's robot state where the object rests), with one controller (not kept)",
    "drop_pilots/drop_probe_perception_grip.md": "The same with the other frame's grip opening alone "
    "(--table-state-of grip; not kept)",
    "drop_pilots/state_probe_table.md": "What the --table-state body pilot's estimate reads (validation reach frames)",
    "drop_pilots/state_probe_grip.md": "The same for the --table-state-of grip body pilot",
    "drop_pilots/state_probe_after_drop_table.md": "The --table-state body pilot on the frames after a drop",
    "drop_pilots/state_probe_after_drop_grip.md": "The --table-state-of grip body pilot on the frames after a drop",
    "drop_pilots/slip_probe_slot.md": "A slip (validation): the forced drop, then the fingers held closed on "
    "nothing for 10 steps before stage 7 takes over",
    "drop_pilots/slip_probe_closed.md": "The same slip for the closed-grip body pilot",
    "drop_pilots/slip_probe_table.md": "The same slip for the --table-state body pilot",
    "drop_pilots/slip_probe_grip.md": "The same slip for the --table-state-of grip body pilot",
    "slot_probe_slot.md": "Stage 7's slot look, trained on 12,000 fresh bin scenes beside stage 6's body: the "
    "same 250 validation bins",
    "slot_probe_1000_release_validation.md": "Stage 6's slot head on 1,000 more validation bins (seed 4)",
    "slot_probe_1000_slot_validation.md": "Stage 7's slot look on the same 1,000 validation bins",
    "slot_probe_1000_release_test.md": "Stage 6's slot head on 1,000 test bins (final checkpoints, once)",
    "slot_probe_1000_slot_test.md": "Stage 7's slot look on the same 1,000 test bins",
    "perception_table_slot.md": "What stage 7's perception (stage 6 with the slot look) sees: errors per coordinate",
    "verifier_probe.md": "The receptacle verifier's rule settings on 1,000 fresh two-container first frames "
    "(validation textures, seed 3)",
    "perception_table_verifier.md": "What stage 7 with the receptacle verifier sees: errors per coordinate (its "
    "push rows aim 3 cm past a container's goal, and the goal columns carry that margin)",
    "perception_table_locator.md": "What the verifier body with the receptacle locator sees: errors per "
    "coordinate (a pick's receptacle located on its first frame; pushes as the verifier body's, 3 cm margin)",
    "locator_validation.md": "The locators on fresh validation scenes (first frames; the push locator: frames "
    "from within pushes), step by step",
    "perception_table_target.md": "What the locator body with the target locator sees: errors per coordinate "
    "(a pick's target located on its first frame and held until the fingers close)",
    "perception_table_pushed.md": "What the target body with the push locator sees: errors per coordinate (a "
    "push's receptacle located on every frame; pushes 3 cm past a container's goal, which the goal columns carry)",
    "perception_table_pushed_every3.md": "The same with the push locator on every third frame (--locate-every 3; "
    "validation: the pilot)",
    "rerun_check_pushed.md": "The push locator body's validation rows rerun with the locators' episode constants, "
    "trial by trial",
    "perception_table_one_run.md": "What the body trained in one run from nothing sees: errors per coordinate "
    "(pushes --push-margin 3 --locate-every 3)",
    "perception_one_run_cost.md": "What one run from nothing costs: each part's wall time, and the data it reads",
    "ceiling_failures_one_run.md": "The one run's failed trials against the release-point oracle's on the same trials",
    "perception_one_run_long_cost.md": "What the longer one run costs: each part's wall time, and the data it reads",
    "identity_probe_one_run_verified.md": "The target verifier on 2,000 fresh validation first frames, perceived "
    "as a rollout's first: the held target missed, with and without it (and the staged body)",
    "perception_table_one_run_verified.md": "What the one run's body with its target verifier sees: errors per "
    "coordinate (pushes --push-margin 3 --locate-every 3)",
    "ceiling_failures_one_run_verified.md": "The one run with its target verifier: failed trials against the "
    "release-point oracle's on the same trials",
    "perception_table_one_run_seed1_verified.md": "The same recipe again from nothing at other seeds (a "
    "replicate): errors per coordinate",
    "ceiling_failures_one_run_seed1_verified.md": "The replicate's failed trials against the release-point "
    "oracle's on the same trials",
    "perception_one_run_seed1_cost.md": "What the replicate one run costs: each part's wall time, and the data it reads",
    "ceiling_failures_slot.md": "Stage 7's failed trials against the release-point oracle's on the same trials",
    "failure_traces_release_validation.md": "How stage 6's failed validation picks fail, step by step",
    "failure_traces_release.md": "How stage 6's failed test picks fail, step by step (seed 0)",
    "failure_traces_release_seed2.md": "How stage 6's failed test picks fail, step by step (seed 2)",
    "superseded_release_heatmap/identity_probe.md": "The first stage 6 (a heat map for the release "
    "point): 600 validation scenes, the bin's release point found?",
    "reach_probe.md": "Does the perception keep the target through the reach? Expert demos, validation and test",
    "reach_probe_track.md": "The same with tracking (--track 4), validation",
    "pipeline.md": "From nothing to the tables: the recorded stage times",
}


def results_page() -> str:
    out = [
        "# Results",
        "",
        "Generated by `python scripts/docs_results.py` from `results/`; each table names the command that "
        "wrote it. Rows on held-out (test) textures are reported once per final checkpoint; pilots and "
        "choices ran on the validation textures.",
        "",
    ]
    for name, title in TABLES.items():
        path = ROOT / "results" / name
        if path.exists():
            out += [f"## {title}", "", f"`results/{name}`:", "", path.read_text().strip(), ""]
    out += ["## Every results file", "", "| file | command | revision | seed |", "| --- | --- | --- | --- |"]
    for path in sorted((ROOT / "results").rglob("*.json")):
        r = json.loads(path.read_text())
        rel = path.relative_to(ROOT).as_posix()
        out.append(f"| `{rel}` | `{r.get('command', '?')}` | `{str(r.get('git_rev', '?'))[:10]}` | {r.get('seed')} |")
    return "\n".join(out) + "\n"


def readme(text: str) -> str:
    start, end = text.index(BEGIN), text.index(END)
    table = readme_rows((ROOT / "results" / "primitives_table.md").read_text())
    return text[: start + len(BEGIN)] + "\n" + table + "\n" + text[end:]


def readme_rows(table: str) -> str:
    """The README's share of ``results/primitives_table.md``: its header, each checkpoint's
    pooled test rows (a checkpoint with none keeps its rows), and its closing line."""
    lines = table.strip().splitlines()
    rows = [line for line in lines[2:] if line.startswith("|")]
    key = [(r.split("|")[1].strip().strip("*"), r.split("|")[3].strip()) for r in rows]  # policy, suite
    pooled = {k for k, r in zip(key, rows, strict=True) if "pooled" in r}
    kept = [r for k, r in zip(key, rows, strict=True) if "pooled" in r or k not in pooled]
    rest = [line for line in lines[2:] if not line.startswith("|")]
    return "\n".join([*lines[:2], *kept, *rest])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check that the pages are up to date")
    a = ap.parse_args()
    pages = {ROOT / "docs" / "results.md": results_page(), ROOT / "README.md": readme((ROOT / "README.md").read_text())}
    stale = [p for p, text in pages.items() if not p.exists() or p.read_text() != text]
    if a.check:
        for p in stale:
            print(f"{p.relative_to(ROOT)} is out of date: run python scripts/docs_results.py", file=sys.stderr)
        return 1 if stale else 0
    for p, text in pages.items():
        p.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
