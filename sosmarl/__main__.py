import sys

from sosmarl.cli import main

sys.exit(main())
