"""Regenerate the parameter tables of README.md from the nodes' own declarations.

The tables sit between ``<!-- params:NODE -->`` and ``<!-- /params -->`` markers. Each node
declares its parameters once (``ParamDecl`` lists); this script renders them, so the README
cannot drift from the code: ``tests/test_readme.py`` fails when the README is stale.

Usage: ``python tools/readme_params.py`` rewrites README.md; ``--check`` only compares.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
MARKER = re.compile(r"(<!-- params:(\w+) -->\n)(.*?)(<!-- /params -->)", re.S)


def declarations() -> dict[str, list]:
    """Every node's parameter declarations, by node name."""
    from sea_bringup_scripts.recorder_node import RECORDER_DECLS
    from sea_controller.node_params import parameter_decls
    from sea_plant.driver import LoopbackTransport, driver_decls
    from sea_plant.node_params import plant_decls
    from sea_trajectory.schedule import trajectory_decls

    return {
        "plant_node": plant_decls(),
        "driver_node": driver_decls(LoopbackTransport),
        "trajectory_node": trajectory_decls(),
        "dsc_node": parameter_decls("dsc"),
        "bc_node": parameter_decls("bc"),
        "adaptive_dsc_node": parameter_decls("adaptive"),
        "recorder_node": list(RECORDER_DECLS),
    }


def table(decls: list) -> str:
    """A markdown table: name, default, meaning with unit, allowed values, read-only."""
    lines = ["| parameter | default | meaning, unit | allowed | read-only |", "|---" * 5 + "|"]
    for d in decls:
        allowed = d.allowed.replace(" | ", " or ")
        ro = "yes" if d.read_only else "no (validated at run time)"
        lines.append(f"| `{d.name}` | `{d.default!r}` | {d.meaning} | {allowed} | {ro} |")
    return "\n".join(lines) + "\n"


def render(text: str) -> str:
    """``text`` with every marked table regenerated."""
    decls = declarations()

    def repl(m: re.Match) -> str:
        return m.group(1) + table(decls[m.group(2)]) + m.group(4)

    return MARKER.sub(repl, text)


def main() -> int:
    """Rewrite README.md, or with ``--check`` exit 1 when it is stale."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare, exit 1 if stale")
    args = parser.parse_args()
    text = README.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print("README.md parameter tables are stale: run python tools/readme_params.py")
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
