import sys

from sculptjax.cli import main

sys.exit(main())
