import sys

from revind.cli import main

sys.exit(main())
