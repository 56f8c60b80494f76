import sys

from reloc.cli import main

sys.exit(main())
