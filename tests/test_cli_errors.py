"""What the command line and the library say when used wrongly: every command's help (each flag documented,
no None among the choices or the defaults), output paths checked before any work, a collection that yields
no windows, and a plain int where a PRNG key belongs. `test_bad_inputs.py` holds the table of bad
command lines."""

import contextlib
import dataclasses
import io

import jax
import numpy as np
import pytest
from tyro._docstrings import get_field_docstring

from fdm_jax.__main__ import COMMANDS, _load, main
from fdm_jax.data import commands
from fdm_jax.io import Output, output_problem
from fdm_jax.train import augment


@pytest.fixture(scope="module")
def helps(tmp_path_factory):
    """Every command's --help text, rendered afresh (the cache in a directory of its own)."""
    texts = {}
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("fdm_jax.cli_parse.HELP_CACHE", tmp_path_factory.mktemp("help"))
        patch.setenv("COLUMNS", "200")
        for name in COMMANDS:
            with contextlib.redirect_stdout(io.StringIO()) as out:
                main([name, "--help"])
            texts[name] = out.getvalue()
    return texts


@pytest.mark.parametrize("name", COMMANDS)
def test_help_shows_no_none(helps, name):
    text = helps[name]
    assert f"usage: python -m fdm_jax {name}" in text
    assert "None" not in text, text  # neither {None}|INT, {None,best,mean} nor "(default: None)"


@pytest.mark.parametrize("name", COMMANDS)
def test_every_flag_has_help_text(name):
    cls = _load(COMMANDS[name][0])
    undocumented = [f.name for f in dataclasses.fields(cls) if not get_field_docstring(cls, f.name, ())]
    assert not undocumented, f"{name}: no docstring for {undocumented}"


def test_a_fixed_set_flag_lists_its_choices(helps):
    assert "--model {fdm,kim}" in helps["train"]
    assert "--execute {best,mean}" in helps["navigate"]


def test_a_cached_help_is_the_one_rendered(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("fdm_jax.cli_parse.HELP_CACHE", tmp_path)
    main(["train", "--help"])
    rendered = capsys.readouterr().out
    monkeypatch.setattr("tyro.cli", lambda *args, **kwargs: pytest.fail("the help was rendered again"))
    main(["train", "--help"])
    assert capsys.readouterr().out == rendered and "--model {fdm,kim}" in rendered


@pytest.mark.parametrize("kind, setup, problem", [
    (Output.FILE, lambda d: d, "is a directory; give a file path"),
    (Output.DIRECTORY, lambda d: (d / "f").write_text("") or d / "f", "is a file; give a directory path"),
    (Output.DIRECTORY, lambda d: (d / "f").write_text("") or d / "f" / "sub", "cannot be created: "),
    (Output.FILE, lambda d: d / "new" / "result.json", None),
    (Output.DIRECTORY, lambda d: d / "new" / "run", None),
])
def test_an_output_path_is_checked_for_what_it_must_become(tmp_path, kind, setup, problem):
    found = output_problem(setup(tmp_path), kind)
    assert found == problem if problem is None else problem in found


def test_a_collection_without_windows_names_the_fix(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["collect", "--platform", "quadruped_scripted", "--world", "plane", "--envs", "1", "--seconds", "6",
              "--backend", "mujoco", "--windows-per-env-s", "0", "--no-progress", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert "holds no windows" in err and "more --envs, --seconds or --windows-per-env-s" in err, err


@pytest.mark.parametrize("call", [
    lambda key: commands.command_init(key),
    lambda key: commands.command_next(commands.command_init(jax.random.key(0)), key),
    lambda key: commands.sample_command_sequence(key, 3),
    lambda key: commands.command_schedule(key, 2, 50, commands.CommandConfig()),
    lambda key: commands.random_command_rollout("quadruped_scripted", None, "mujoco", key, 1, 1.0),
    lambda key: augment.augment_batch(key, {"history_proprio": np.zeros((1, 2, 3)),
                                            "height_scan": np.zeros((1, 4, 4))}, augment.AugmentConfig()),
])
def test_a_public_function_taking_a_key_names_the_fix_for_a_plain_int_or_raw_key_data(call):
    with pytest.raises(ValueError, match=r"key must be a PRNG key, got int; pass jax.random.key\(seed\)"):
        call(0)
    with pytest.raises(ValueError, match="raw key data.*jax.random.key"):
        call(jax.random.PRNGKey(0))
