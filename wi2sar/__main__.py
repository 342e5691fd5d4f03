import sys

from wi2sar.cli.main import main

sys.exit(main())
