import sys

from robotapp.cli import main

sys.exit(main())
