"""The command line's front: fast start-up, the command table, ``-q`` on either side of the command."""

from __future__ import annotations

import argparse
import subprocess
import sys

from scenelabel.cli import COMMAND_MODULES, build_parser, main


def test_version_imports_no_command_module():
    code = (
        "import sys; from scenelabel.cli import main\n"
        "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in sys.modules if m.startswith('scenelabel.cli.') or m.split('.')[0] in "
        "('numpy', 'trimesh', 'sklearn', 'scipy', 'numba', 'tqdm', 'matplotlib')]\n"
        "print('HEAVY', heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "scenelabel 0.1.0" in out and "HEAVY []" in out


def test_the_command_table_matches_what_each_module_registers():
    for module, commands in COMMAND_MODULES.items():
        parser = build_parser([module])
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        assert set(sub.choices) == set(commands), module


def test_quiet_before_or_after_the_command(tmp_path, capsys):
    from scenelabel import progress

    for argv in (["-q", "info", str(tmp_path / "missing.pcd")], ["info", str(tmp_path / "missing.pcd"), "-q"]):
        progress.set_quiet(False)
        assert main(argv) == 2
        assert progress.quiet_requested()
    progress.set_quiet(False)
    assert main(["info", str(tmp_path / "missing.pcd")]) == 2 and not progress.quiet_requested()
    assert "no such file" in capsys.readouterr().err


def test_training_options_show_hmp3d_defaults_and_pass_on_only_what_is_given():
    code = (
        "import sys; from scenelabel.cli import build_parser\n"
        "parser = build_parser(['scene'])\n"
        "print('NUMBA', 'numba' in sys.modules)\n"
        "try:\n    parser.parse_args(['train', '--help'])\nexcept SystemExit:\n    pass\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    from scenelabel.cli._options import given
    from scenelabel.features.hmp import HMP3D

    defaults = HMP3D().get_params()
    assert "NUMBA False" in out  # the defaults are looked up only when the help is shown
    assert f"(default {','.join(map(str, defaults['n_atoms']))})" in " ".join(out.split())
    args = build_parser(["scene"]).parse_args(["train", "--samples", "s", "-o", "m", "--sparsity", "3,4"])
    assert given(args, "n_atoms", "n_nonzero_coefs", "pool_size") == {"n_nonzero_coefs": (3, 4)}
