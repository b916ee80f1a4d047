"""Write the table shipped with electroloc-exact-spheres, from the solver: the only way that file is made.

Run from a clone, in an environment with electroloc and this plugin
installed::

    python plugins/exact-spheres/build_shipped_table.py

It builds the table of :data:`electroloc_exact_spheres.SHIPPED_PARAMETERS`
(the other parameters at their defaults) with the code that builds any
table (``NumericSensor._build``: the solver at every node and at the check
points), and writes it, with its key and the versions that built it, to
``electroloc_exact_spheres/tables/exact-spheres.npz``. It takes as long as
a first tabulation (3 to 5 minutes on 2 cores). Commit the file with the
change that made it necessary (a change of the solver, the grid or the
table format); electroloc verifies it against the solver before each first
use (docs/solver.md).
"""

from __future__ import annotations

import json
from pathlib import Path

from electroloc import plugins
from electroloc.sensor.numeric import write_shipped_table
from electroloc_exact_spheres import SHIPPED_PARAMETERS, SHIPPED_TABLE


def main() -> None:
    model = plugins.load_sensor("four-hemispheres-exact")  # through the loader: it knows its distribution
    target = Path(__file__).resolve().parent / "electroloc_exact_spheres" / SHIPPED_TABLE
    target.parent.mkdir(exist_ok=True)
    meta = write_shipped_table(model, SHIPPED_PARAMETERS, target)
    print(f"wrote {target} ({target.stat().st_size:,} bytes) in {meta['seconds']} s")
    print(json.dumps(meta["built_with"]))


if __name__ == "__main__":
    main()
