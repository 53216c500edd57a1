"""The command line: help, one-line errors with exit status 2, and a tiny end-to-end fit."""

import json

import pytest

from csglab.cli import build_parser, load_primitives, main
from csglab.metrics import KEYS


def test_help_documents_every_option(capsys):
    with pytest.raises(SystemExit) as e:
        main(["fit", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for action in build_parser()._subparsers._group_actions[0].choices["fit"]._actions:
        for flag in action.option_strings:
            assert flag in text
        assert action.help


@pytest.mark.parametrize("argv, needle", [
    (["fit", "--sample", "room_000", "--k-total", "12", "--k-neg", "12", "--out", "OUT"], "k_neg"),
    (["fit", "--rgb", "nope.png", "--depth", "nope.png", "--camera", "nope.json", "--k-total", "4",
      "--k-neg", "0", "--out", "OUT"], "missing file"),
    (["fit", "--sample", "no_such_room", "--k-total", "4", "--k-neg", "0", "--out", "OUT"], "unknown sample"),
    (["fit", "--k-total", "4", "--k-neg", "0", "--out", "OUT"], "input frame"),
    (["fit", "--sample", "room_000", "--k-total", "4", "--k-neg", "-1", "--out", "OUT"], "--k-neg"),
    (["fit", "--sample", "room_000", "--k-total", "4", "--k-neg", "0", "--steps", "0", "--out", "OUT"],
     "--steps"),
    (["fit", "--bogus"], "error"),
    (["frobnicate"], "error"),
])
def test_bad_input_exits_2_with_one_line(argv, needle, tmp_path, capsys):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


def test_fit_writes_the_four_files(tmp_path):
    out = tmp_path / "run"
    code = main(["fit", "--sample", "room_000", "--k-total", "4", "--k-neg", "1", "--steps", "3",
                 "--size", "30x40", "--n-free", "3000", "--mesh-resolution", "24", "--quiet",
                 "--out", str(out)])
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(KEYS) <= set(m) and {"seconds", "k_total", "k_neg", "faces", "steps", "seed"} <= set(m)
    assert (m["k_total"], m["k_neg"], m["steps"]) == (4, 1, 3) and m["absrel"] >= 0
    prims, norm, cam = load_primitives(out / "primitives.json")
    assert (prims.k_total, prims.k_neg) == (4, 1) and (cam.width, cam.height) == (40, 30)
    assert norm.scale > 0
    assert (out / "mesh.glb").stat().st_size > 0 and (out / "render.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(out.glob(".*tmp"))


def test_ctrl_c_is_one_line_and_exit_status_130(monkeypatch, capsys):
    import csglab.cli as cli

    def interrupted(_args):
        raise KeyboardInterrupt

    real = cli.build_parser

    def parser_with_interrupted_run():
        p = real()
        p.set_defaults(run=interrupted)
        for action in p._subparsers._group_actions:
            for sub in action.choices.values():
                sub.set_defaults(run=interrupted)
        return p

    monkeypatch.setattr(cli, "build_parser", parser_with_interrupted_run)
    argv = ["fit", "--sample", "room_000", "--k-total", "4", "--k-neg", "1", "--out", "unused"]
    assert cli.main(argv) == 130
    assert capsys.readouterr().err.strip() == "csglab fit: interrupted"


@pytest.mark.parametrize("extra, message", [
    (["--k-total", str(10 ** 9)], "k_total must be an integer in 1..1024"),
    (["--faces", str(10 ** 9)], "faces must be an integer in 4..256"),
    (["--n-free", str(10 ** 12)], "n_free (--n-free) must be in 0..50,000,000"),
    (["--size", "100000x100000"], "at most 8192 pixels a side"),
    (["--mesh-resolution", "3000"], "must be an integer in 8..512"),
])
def test_huge_values_are_refused_in_one_line(tmp_path, capsys, extra, message):
    from csglab.cli import main

    args = {"--k-total": "4", "--k-neg": "1", "--steps": "2", "--size": "36x48", "--n-free": "2000",
            "--faces": "6", "--mesh-resolution": "16"}
    args.update(dict(zip(extra[::2], extra[1::2])))
    argv = ["fit", "--sample", "room_000", "--quiet", "--out", str(tmp_path / "o")]
    for k, v in args.items():
        argv += [k, v]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "o").exists()
