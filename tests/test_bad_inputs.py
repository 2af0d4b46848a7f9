"""Bad inputs through the command line, one row each: the exit code and a phrase of the one message a user
sees (never a traceback). In-process, so the table stays fast; `test_cli.py` runs a few in a real
subprocess. Classes: flags, missing or foreign files, damaged files, runs and data that do not fit, and
destructive commands that must not destroy."""

import json
import shutil

import pytest

from fdm_jax.__main__ import main
from fdm_jax.data import storage

COLLECT = ["collect", "--platform", "quadruped_scripted", "--world", "plane", "--envs", "2", "--seconds", "6",
           "--backend", "mujoco", "--no-progress"]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A tiny collection, a one-epoch run trained on it, and damaged copies of both."""
    root = tmp_path_factory.mktemp("bad_inputs")
    main(COLLECT + ["--out", str(root / "data")])
    main(["train", "--data", str(root / "data"), "--out", str(root / "run"), "--epochs", "1", "--batch-size", "4",
          "--val-fraction", "0.5", "--no-progress"])
    shutil.copytree(root / "data", root / "no_chunk")
    next(p for p in (root / "no_chunk" / storage.STORE_NAME / "windows" / "height_scan" / "c").rglob("*")
         if p.is_file()).unlink()
    shutil.copytree(root / "data", root / "bad_meta")
    (root / "bad_meta" / storage.METADATA_NAME).write_text("{not json")
    shutil.copytree(root / "run", root / "bad_run")
    (root / "bad_run" / "run.json").write_text("{not json")
    (root / "not_export.fdmx").write_text("no zip")
    shutil.copytree(root / "data", root / "bad_progress")
    (root / "bad_progress" / storage.METADATA_NAME).unlink()  # an interrupted collection, its progress damaged
    (root / "bad_progress" / storage.PROGRESS_NAME).write_text("{\"batches")
    shutil.copytree(root / "run", root / "no_family")
    meta = json.loads((root / "run" / "run.json").read_text())
    (root / "no_family" / "run.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "family"}))
    (root / "report").mkdir()
    (root / "report" / "report.md").write_text("# an earlier report\n")
    return root


# (argv with {d} = the fixture's directory, exit code, phrase of the message)
ROWS = [
    # flags
    (COLLECT + ["--out", "{d}/x", "--envs", "0"], 2, "--envs must be positive and finite, got 0"),
    (COLLECT + ["--out", "{d}/x", "--seconds", "-1"], 2, "--seconds must be positive"),
    (COLLECT + ["--out", "{d}/x", "--seconds", "inf"], 2, "--seconds must be positive and finite, got inf"),
    (COLLECT + ["--out", "{d}/x", "--planner-share", "1.5"], 2, "--planner-share must be in [0, 1]"),
    (COLLECT + ["--out", "{d}/x", "--planner-share", "0.5"], 2, "needs --planner-run"),
    (COLLECT + ["--out", "{d}/x", "--planner-explore", "-0.1"], 2, "--planner-explore must be a probability"),
    (COLLECT + ["--out", "{d}/x", "--platform", "hexapod"], 2, "invalid choice 'hexapod'"),
    (COLLECT + ["--out", "{d}/x", "--world", "mars"], 2, "mars"),
    (COLLECT + ["--out", "{d}/x", "--backend", "gpu"], 2, "gpu"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--epochs", "0"], 2, "--epochs must be positive, got 0"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--batch-size", "0"], 2, "--batch-size must be positive"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--lr", "0"], 2, "--lr must be"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--val-fraction", "1.5"], 2, "--val-fraction must lie"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--weight-decay", "nan"], 2, "--weight-decay must be"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--weight-decay", "-1"], 2, "--weight-decay must be"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--max-windows", "0"], 2, "--max-windows must be positive"),
    (["train", "--out", "{d}/x", "--rounds", "-1"], 2, "--rounds must be >= 0"),
    (["train", "--out", "{d}/x"], 2, "give either --data"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--resume", "--overwrite"], 2, "give one of them"),
    (["navigate", "--world", "nav4d", "--planner", "heuristic", "--out", "{d}/x"], 2, "invalid choice 'nav4d'"),
    (["navigate", "--world", "nav2d", "--planner", "astar", "--out", "{d}/x"], 2, "invalid choice 'astar'"),
    (["navigate", "--world", "nav2d", "--planner", "heuristic", "--out", "{d}/x", "--episodes", "0"], 2,
     "--episodes must be a positive integer"),
    (["navigate", "--world", "nav2d", "--planner", "heuristic", "--out", "{d}/x", "--replan-ticks", "0"], 2,
     "--replan-ticks must be a positive integer"),
    (["navigate", "--world", "nav2d", "--planner", "fdm", "--out", "{d}/x"], 2, "needs --run"),
    (["navigate", "--world", "nav2d", "--planner", "oracle", "--run", "{d}/run", "--out", "{d}/x"], 2,
     "leave out --run"),
    (["export", "--run", "{d}/run", "--out", "{d}/x.fdmx", "--population", "0"], 2,
     "--population must be a positive integer"),
    (["export", "--run", "{d}/run", "--out", "{d}/x.fdmx", "--platforms", "tpu"], 2, "choose from cpu, cuda"),
    # flags refused as they are parsed, in one line
    (COLLECT + ["--out", "{d}/x", "--seconds", "abc"], 2, "--seconds takes FLOAT, got 'abc'"),
    (COLLECT + ["--out", "{d}/x", "--envs", "2.5"], 2, "--envs takes INT, got '2.5'"),
    (["navigate", "--world", "nav2d", "--planner", "heuristic", "--out", "{d}/x", "--execute", "None"], 2,
     "invalid choice 'None' for --execute; choose from best, mean"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--model", "gpt"], 2, "choose from fdm, kim"),
    (COLLECT + ["--out", "{d}/x", "--bogus"], 2, "unrecognized --bogus"),
    (["collect", "--world", "plane"], 2, "missing --platform, --out"),
    (["bench", "plan", "--json", "{d}"], 2, "--json {d} is a directory; give a file path"),
    (["eval", "--run", "{d}/run", "--test", "{d}/data", "--out", "{d}/data/metadata.json"], 2,
     "metadata.json is a file; give a directory path"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--tensorboard", "{d}/data/metadata.json/tb"], 2,
     "cannot be created: {d}/data/metadata.json is a file"),
    # missing or foreign files
    (["train", "--data", "{d}/nowhere", "--out", "{d}/x"], 2, "no collection at"),
    (["train", "--data", "{d}/run", "--out", "{d}/x"], 2, "is a training run, not a collection"),
    (["train", "--data", "{d}/data/metadata.json", "--out", "{d}/x"], 2,
     "{d}/data/metadata.json is a file, not a collection: pass its directory {d}/data"),
    (["eval", "--run", "{d}/nowhere", "--test", "{d}/data", "--out", "{d}/x"], 2,
     "{d}/nowhere is not a training run: it does not exist (train one with"),
    (["eval", "--run", "{d}/data", "--test", "{d}/data", "--out", "{d}/x"], 2,
     "{d}/data is not a training run: it is a collection (`collect --out`): train on it with "
     "`python -m fdm_jax train --data {d}/data`"),
    (["eval", "--run", "{d}/run/run.json", "--test", "{d}/data", "--out", "{d}/x"], 2,
     "it is a file; pass its directory {d}/run"),
    (["eval", "--run", "{d}/nowhere", "--test", "{d}/data", "--out", "{d}/x"], 2, "is not a training run"),
    (["eval", "--run", "{d}/run", "--test", "{d}/nowhere", "--out", "{d}/x"], 2, "no collection at"),
    (["eval", "--run", "{d}/run", "--run", "{d}/run", "--test", "{d}/data", "--out", "{d}/x"], 2, "both method"),
    (["navigate", "--world", "nav2d", "--planner", "kim", "--run", "{d}/run", "--out", "{d}/x"], 2,
     "holds a 'fdm' model, not 'kim'"),
    (["export", "--run", "{d}/data", "--out", "{d}/x.fdmx"], 2, "is not a training run"),
    (COLLECT + ["--out", "{d}/x", "--planner-share", "0.5", "--planner-run", "{d}/nowhere"], 2,
     "is not a training run"),
    (["import-bag", "{d}/nowhere.bag", "--out", "{d}/x"], 2, "no bag at {d}/nowhere.bag"),
    (["import-bag", "{d}/data", "--out", "{d}/x"], 2, "{d}/data is not a ROS bag"),
    # damaged files
    (["train", "--data", "{d}/no_chunk", "--out", "{d}/x"], 2, "lacks 1 of its"),
    (["train", "--data", "{d}/bad_meta", "--out", "{d}/x"], 2, "metadata.json is corrupt"),
    (["eval", "--run", "{d}/bad_run", "--test", "{d}/data", "--out", "{d}/x"], 2, "run.json is corrupt"),
    (["eval", "--run", "{d}/no_family", "--test", "{d}/data", "--out", "{d}/x"], 2,
     "no_family/run.json lacks family: it was not written by fdm_jax or was edited"),
    (COLLECT + ["--out", "{d}/bad_progress", "--resume"], 2, "progress.json is corrupt"),
    # work that must not be lost
    (COLLECT + ["--out", "{d}/data"], 2, "pass --overwrite to replace it or --resume"),
    (COLLECT + ["--out", "{d}/run", "--overwrite"], 2, "is not a fdm_jax collection; refusing to delete it"),
    (["train", "--data", "{d}/data", "--out", "{d}/run"], 2, "already holds a run"),
    (["import-bag", "{d}/nowhere.bag", "--out", "{d}/data"], 2, "{d}/data exists; pass --overwrite"),
    (["train", "--data", "{d}/no_chunk", "--out", "{d}/run", "--overwrite"], 2, "lacks 1 of its"),
    (COLLECT + ["--out", "{d}/x", "--resume"], 2,
     "--resume: there is no collection at {d}/x to continue; leave out --resume to start it"),
    (["train", "--data", "{d}/data", "--out", "{d}/x", "--resume"], 2,
     "--resume: there is no run at {d}/x to continue; leave out --resume to start it"),
    (["train", "--data", "{d}/no_chunk", "--out", "{d}/run", "--resume"], 2,
     "cannot resume {d}/run: its data is"),
    (["train", "--data", "{d}/data", "--val-fraction", "0.5", "--out", "{d}/run", "--resume", "--model", "kim"], 2,
     "cannot resume {d}/run: its family is 'fdm', this run's is 'kim'"),
    (["eval", "--run", "{d}/run", "--test", "{d}/data", "--out", "{d}/report"], 2,
     "{d}/report already holds a report; pass --overwrite to replace it"),
]


@pytest.mark.parametrize("argv, code, phrase", ROWS, ids=[" ".join(r[0][:1] + r[0][-2:]) for r in ROWS])
def test_a_bad_input_is_one_clear_message(made, capsys, argv, code, phrase):
    before = {p: p.stat().st_mtime_ns for p in made.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit) as exit_info:
        main([a.format(d=made) for a in argv])
    err = capsys.readouterr().err
    assert exit_info.value.code == code, err
    assert phrase.format(d=made) in err and "Traceback" not in err, err
    after = {p: p.stat().st_mtime_ns for p in made.rglob("*") if p.is_file()}
    assert {p: t for p, t in after.items() if p in before} == before, "a refused command changed a file"
    assert not (made / "x").exists() and not (made / "x.fdmx").exists(), "a refused command left output"


def test_the_made_run_and_data_are_sound(made):
    assert json.loads((made / "run" / "metrics.json").read_text())["epochs"] == 1
    assert json.loads((made / "data" / storage.METADATA_NAME).read_text())["integrity"]
