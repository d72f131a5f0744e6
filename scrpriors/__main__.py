"""`python -m scrpriors`, as `torchrun -m scrpriors pretrain-encoder ...` starts each process."""

import sys

from scrpriors.cli import main

sys.exit(main())
