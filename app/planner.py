"""The Qt desktop planner (not built yet).

`make app` runs this module. The planner window is a later issue; until then
this entry point says so instead of pretending. The night planning itself is
available from the command line: `lcsim night --help`.
"""
from __future__ import annotations

import sys


def main() -> int:
    print("The Qt planner is not built yet; plan a night from the command line with: "
          "lcsim night --help", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
