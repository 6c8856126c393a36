"""One ``main(argv)`` and one exit-code rule for every command, and a README table that matches ``-h``.

No sockets here: the failures below are ones a command finds before it connects anywhere
(tests/integration/test_cli_exit_codes.py has the unreachable-daemon cases).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import re
from pathlib import Path

import pytest

from motionwords.clients import command
from motionwords.daemon import cli
from motionwords.protocol.errors import MotionwordsError, UsageError

README = Path(__file__).resolve().parents[2] / "README.md"
#: Every module with a ``main(argv)``: the mounted subcommands plus the synthetic-library script.
MODULES = sorted({module for module, _ in cli.CLIENT_COMMANDS.values()} | {"motionwords.clients.synth"})


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # test-only peek
    return dict(sub.choices)


@pytest.mark.parametrize("name", MODULES)
def test_every_command_module_has_the_same_main_run_and_add_arguments(name):
    module = importlib.import_module(name)
    sig = inspect.signature(module.main)
    assert list(sig.parameters) == ["argv"] and sig.parameters["argv"].default is None
    assert sig.parameters["argv"].annotation in ("list[str] | None",) and sig.return_annotation == "int"
    assert list(inspect.signature(module.run).parameters) == ["args"]
    assert list(inspect.signature(module.add_arguments).parameters) == ["parser"]


@pytest.mark.parametrize("name", sorted(cli.CLIENT_COMMANDS) + ["build", "query", "serve"])
def test_an_unknown_flag_is_a_usage_error_and_help_is_success_for_every_subcommand(name, capsys):
    assert cli.main([name, "--no-such-flag"]) == command.EXIT_USAGE
    # argparse's line: the subcommand's parser, or the top one for an unknown flag after a complete command.
    assert re.match(rf"motionwords( {name})?: error: ", capsys.readouterr().err.strip().splitlines()[-1])
    assert cli.main([name, "-h"]) == command.EXIT_OK
    assert f"usage: motionwords {name}" in capsys.readouterr().out


@pytest.mark.parametrize("name", MODULES)
def test_each_module_main_runs_on_its_own_with_the_same_codes(name, capsys):
    module = importlib.import_module(name)
    assert module.main(["--no-such-flag"]) == command.EXIT_USAGE
    assert module.main(["-h"]) == command.EXIT_OK
    assert "usage:" in capsys.readouterr().out


def _one_error_line(capsys, command_name: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"motionwords {command_name}: error: ") and "Traceback" not in err[0]
    return err[0]


def test_a_missing_index_fails_the_job_with_exit_1_naming_it(tmp_path, capsys):
    missing = tmp_path / "no.index"
    (tmp_path / "a.bvh").write_text("not used\n")
    assert cli.main(["query", str(missing), str(tmp_path / "a.bvh")]) == command.EXIT_FAILED
    assert f"{missing}: no index there: the path does not exist (build one with" in _one_error_line(capsys, "query")
    assert cli.main(["tag", str(tmp_path / "a.bvh"), "--index", str(missing), "-o", str(tmp_path / "t.csv"),
                     "--quiet"]) == command.EXIT_FAILED
    assert f"{missing}: no index there" in _one_error_line(capsys, "tag")
    assert not (tmp_path / "t.csv").exists()
    assert cli.main(["serve", "--index", str(tmp_path / "a.bvh")]) == command.EXIT_FAILED
    assert "no index there: the path is not a folder" in _one_error_line(capsys, "serve")


def test_usage_errors_exit_2_in_one_line(tmp_path, capsys):
    assert cli.main(["serve"]) == command.EXIT_USAGE  # --index is needed unless --print-config
    assert "--index INDEX" in _one_error_line(capsys, "serve")
    assert cli.main(["tag", "a.bvh", "-o", str(tmp_path / "t.csv")]) == command.EXIT_USAGE  # no --index, no --daemon
    assert "--index" in _one_error_line(capsys, "tag")
    assert cli.main(["replay", "a.bvh", "--osc", "nowhere"]) == command.EXIT_USAGE
    assert "--osc must be HOST:PORT" in _one_error_line(capsys, "replay")
    assert cli.main(["ctl", "ping", "--all", "tcp://127.0.0.1:1"]) == command.EXIT_USAGE
    assert "--all works with status only" in _one_error_line(capsys, "ctl")
    assert cli.main(["ctl", "set_params", "top_k"]) == command.EXIT_USAGE
    assert "not KEY=VALUE" in _one_error_line(capsys, "ctl")
    # argparse's own refusals: its usage line, then the error line.
    assert cli.main(["query", "idx", "a.bvh", "--top", "0"]) == command.EXIT_USAGE
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "motionwords query: error: argument --top: must be an integer >= 1, got 0")


def test_a_bad_set_key_names_the_key_and_the_valid_ones(capsys):
    assert cli.main(["serve", "--print-config", "--set", "window.hop=0.2"]) == command.EXIT_USAGE
    line = _one_error_line(capsys, "serve")
    assert "'window.hop'" in line and "unknown key" in line
    assert all(key in line for key in ("hop_s", "window_s", "top_k", "min_fill", "event_min_fill"))
    assert cli.main(["serve", "--print-config", "--set", "windows.hop_s=0.2"]) == command.EXIT_USAGE
    line = _one_error_line(capsys, "serve")
    assert "'windows'" in line and "window" in line.split("known keys here:")[1]
    assert cli.main(["serve", "--print-config", "--set", "window.hop_s"]) == command.EXIT_USAGE
    assert "section.key=value" in _one_error_line(capsys, "serve")
    assert cli.main(["serve", "--print-config", "--set", "window.hop_s=0.2"]) == command.EXIT_OK
    assert "hop_s = 0.2" in capsys.readouterr().out


def test_a_job_error_and_a_usage_error_map_to_their_codes():
    def fails(_args):
        raise MotionwordsError("the daemon did not answer")

    def misused(_args):
        raise UsageError("--count must be >= 1")

    def interrupted(_args):
        raise KeyboardInterrupt

    def disk_full(_args):
        raise OSError(28, "No space left on device", "out.csv")

    ns = argparse.Namespace()
    assert command.run_job("motionwords x", fails, ns) == 1
    assert command.run_job("motionwords x", misused, ns) == 2
    assert command.run_job("motionwords x", disk_full, ns) == 1
    assert command.run_job("motionwords x", interrupted, ns) == 130
    assert command.run_job("motionwords x", lambda _args: 0, ns) == 0


# --------------------------------------------------------------------------- README agreement

def _readme_rows() -> dict[str, str]:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Commands", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        match = re.match(r"\| `motionwords ([a-z]+)([^`]*)`", line)
        if match:
            rows.setdefault(match.group(1), "")
            rows[match.group(1)] += match.group(2) + " "
    return rows


def test_every_subcommand_of_motionwords_h_is_in_the_readme_table_and_back():
    rows = _readme_rows()
    subcommands = set(_subcommands())
    assert subcommands - set(rows) == set(), "subcommands missing from README's Commands table"
    # `build|tag|eval ... --scheduler` is a shared row; every other row names a real subcommand.
    assert set(rows) - subcommands - {"build"} == set()


def _option_strings(parser: argparse.ArgumentParser) -> set[str]:
    """Every flag of ``parser`` and of its own subcommands (``keys client --allow``)."""
    out: set[str] = set()
    for action in parser._actions:
        out.update(action.option_strings)
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                out |= _option_strings(child)
    return out


def test_every_flag_the_readme_table_shows_is_a_flag_of_that_subcommand():
    parsers = _subcommands()
    for name, usage in _readme_rows().items():
        flags = set(re.findall(r"(?<![\w-])(--?[a-z][a-z-]*)", usage))
        known = _option_strings(parsers[name])
        if name == "build":  # the shared `build|tag|eval ... --scheduler` row
            known |= {"--scheduler"}
        assert flags - known == set(), f"README shows flags `motionwords {name}` does not have"


def test_the_exit_status_table_in_the_readme_matches_the_codes():
    section = README.read_text(encoding="utf-8").split("## Commands", 1)[1].split("\n## ", 1)[0]
    codes = {int(m) for m in re.findall(r"^\| (\d+) \|", section, flags=re.M)}
    assert codes == {command.EXIT_OK, command.EXIT_FAILED, command.EXIT_USAGE, command.EXIT_INTERRUPTED}
    epilog = cli.build_parser().epilog or ""
    assert all(f"{code} " in epilog for code in sorted(codes))
    # Every subcommand's -h ends with the same line.
    assert all(p.epilog == epilog for p in _subcommands().values())


def test_the_readme_ctl_row_and_ctl_h_list_every_control_command():
    from motionwords.protocol.messages import CONTROL_COMMANDS

    section = README.read_text(encoding="utf-8").split("## Commands", 1)[1].split("\n## ", 1)[0]
    row = next(line for line in section.splitlines() if line.startswith("| `motionwords ctl COMMAND"))
    assert all(f"`{cmd}`" in row for cmd in CONTROL_COMMANDS)
    help_text = _subcommands()["ctl"].format_help()
    assert all(cmd in help_text for cmd in CONTROL_COMMANDS)


def test_the_command_module_uses_the_protocol_only():
    # The wire clients (replay, monitor, ctl, proxy) run through it and never load the daemon.
    import ast

    source = Path(command.__file__).read_text(encoding="utf-8")
    imported = {n.module for n in ast.walk(ast.parse(source)) if isinstance(n, ast.ImportFrom) and n.module}
    imported |= {a.name for n in ast.walk(ast.parse(source)) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in imported if m.startswith(("motionwords.daemon", "motionwords.clients"))}


@pytest.mark.parametrize("argv", [
    ["ctl", "ping", "--endpoint", "localhost:5772"],
    ["ctl", "status", "--all", "tcp://127.0.0.1:5772,localhost:5772"],
    ["monitor", "--endpoint", "localhost:5772"],
    ["monitor", "--control", "localhost:5772"],
    ["replay", "a.bvh", "--endpoint", "localhost:5772"],
    ["proxy", "--frontend", "localhost:5772"],
    ["tag", "a.bvh", "-o", "-", "--daemon", "--results", "localhost:5772"],
    ["view", "--control", "localhost:5772"],
])
def test_a_bare_host_port_endpoint_is_a_usage_error_with_the_spelling_to_use(argv, capsys):
    assert cli.main(argv) == command.EXIT_USAGE
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"motionwords {argv[0]}: error: argument --")
    assert "got 'localhost:5772' (did you mean tcp://localhost:5772?)" in last


def test_tag_refuses_an_output_folder_that_does_not_exist_before_any_work(tmp_path, capsys):
    index = tmp_path / "index"
    index.mkdir()  # not a valid index: the folder check must come first, before it is loaded
    out = tmp_path / "no" / "tags.csv"
    assert cli.main(["tag", "a.bvh", "--index", str(index), "-o", str(out)]) == command.EXIT_FAILED
    assert f"cannot write -o {out}: the folder {out.parent} does not exist" in _one_error_line(capsys, "tag")


@pytest.mark.parametrize(("argv", "flag", "rule"), [
    (["replay", "a.bvh", "--speed", "0"], "--speed", "must be > 0.0, got 0.0"),
    (["replay", "a.bvh", "--drop", "1"], "--drop", "must be in [0.0, 1.0), got 1.0"),
    (["replay", "a.bvh", "--jitter-ms", "nan"], "--jitter-ms", "must be >= 0.0, got nan"),
    (["replay", "a.bvh", "--seed", "-1"], "--seed", "must be an integer >= 0, got -1"),
    (["monitor", "--duration-s", "-1"], "--duration-s", "must be > 0.0, got -1.0"),
    (["monitor", "--count", "0"], "--count", "must be an integer >= 1, got 0"),
    (["tag", "a.bvh", "-o", "-", "--daemon", "--speed", "fast"], "--speed", "must be a number, got 'fast'"),
    (["ctl", "ping", "--timeout-ms", "0"], "--timeout-ms", "must be an integer >= 1, got 0"),
])
def test_flag_values_out_of_range_are_usage_errors_before_any_work(argv, flag, rule, capsys):
    assert cli.main(argv) == command.EXIT_USAGE
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"motionwords {argv[0]}: error: argument {flag}: {rule}"


def test_serve_applies_service_log_level_unless_v_asked_for_debug(tmp_path, monkeypatch):
    import logging

    import motionwords.daemon.service as service

    seen: list[int] = []
    monkeypatch.setattr(service, "run_forever", lambda config, index: seen.append(logging.getLogger().level) or 0)
    root = logging.getLogger()
    before = root.level
    try:
        argv = ["serve", "--index", str(tmp_path), "--set", 'service.log_level="ERROR"']
        root.setLevel(logging.DEBUG)  # what -v configured
        assert cli.main(["-v", *argv]) == 0
        assert cli.main(argv) == 0
    finally:
        root.setLevel(before)
    # -v wins over the configured level (run_forever used to reset it); without -v the key applies.
    assert seen == [logging.DEBUG, logging.ERROR]
