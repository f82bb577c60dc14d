"""``python -m geoalign_rl.cli``: the ``geoalign`` command, for launchers that run a module
(``torchrun --nproc-per-node N -m geoalign_rl.cli train ...``)."""

import sys

from geoalign_rl.cli import main

if __name__ == "__main__":
    sys.exit(main())
