import sys

from caal.cli import main

sys.exit(main())
