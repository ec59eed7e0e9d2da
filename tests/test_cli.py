"""The CLI must start on a plain install: optional packages are imported only when used."""

import subprocess
import sys

from splatrig.cli import COMMANDS

# Packages of the optional extras (eval, viewer, dev); a plain `pip install -e .` lacks them.
OPTIONAL = ("scipy", "viser", "igl", "rtree", "PIL", "hypothesis")

_BLOCK = f"""
import sys
for name in {OPTIONAL!r}:
    sys.modules[name] = None  # makes `import name` raise ImportError
from splatrig.cli import main
sys.argv = ["splatrig", *sys.argv[1:]]
main()
"""


def _help(*args):
    return subprocess.run([sys.executable, "-c", _BLOCK, *args, "--help"], capture_output=True, text=True)


def test_every_command_has_help_without_optional_packages():
    top = _help()
    assert top.returncode == 0, top.stderr
    for name in COMMANDS:
        assert name in top.stdout, f"{name} missing from splatrig --help"
        sub = _help(name)
        assert sub.returncode == 0, f"splatrig {name} --help failed:\n{sub.stderr}"
        assert "usage: splatrig " + name in sub.stdout
