import sys

from jaxgrasp.cli import main

sys.exit(main())
