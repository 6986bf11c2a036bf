import sys

from agilesight.app.cli import main

sys.exit(main())
