"""The command line as one package: every subcommand registered by a module of
rcm_drake.cli, and the screenshot command's own checks (which need no browser)."""
import pytest

from rcm_drake import cli

COMMANDS = {"run": "run", "resolve": "run", "list": "run", "bench": "bench", "sweep": "sweep",
            "screenshot": "screenshot", "sim-driver": "lcm", "control": "lcm",
            "from-log": "lcm", "identify": "lcm", "franka-sim": "franka", "soak": "soak",
            "soak-process": "soak"}


def subparsers(parser):
    (action,) = [a for a in parser._actions if a.dest == "command"]
    return action.choices


def test_every_subcommand_is_handled_by_its_cli_module():
    found = subparsers(cli.make_parser())
    assert set(found) == set(COMMANDS)
    for name, p in found.items():
        fn = p.get_default("fn")
        assert fn.__module__ == f"rcm_drake.cli.{COMMANDS[name]}", (name, fn.__module__)


def test_screenshot_of_a_missing_page_is_one_line_and_exit_2(tmp_path, capsys):
    code = cli.main(["screenshot", str(tmp_path / "nope.html"), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "nope.html" in err[0] and "allowed: an existing" in err[0]
    assert not (tmp_path / "x.png").exists()


def test_screenshot_without_chromium_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    page = tmp_path / "index.html"
    page.write_text("<html><body>x</body></html>")
    monkeypatch.setenv("RCM_DRAKE_CHROMIUM", str(tmp_path / "no-such-browser"))
    code = cli.main(["screenshot", str(page), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "chromium not found" in err[0] and "RCM_DRAKE_CHROMIUM" in err[0]


@pytest.mark.parametrize("option, value, allowed", [
    ("--size", "50x50", "WIDTHxHEIGHT, 100 to 4000 pixels each"),
    ("--size", "wide", "WIDTHxHEIGHT"),
    ("--scale", "3", "0.1 to 2"),
    ("--scale", "nan", "0.1 to 2"),
])
def test_screenshot_options_out_of_range_exit_2_naming_the_allowed_values(
        option, value, allowed, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["screenshot", str(tmp_path / "p.html"), "--out", str(tmp_path / "x.png"),
                  option, value])
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert option in err and repr(value) in err and allowed in err
