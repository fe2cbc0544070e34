import sys

from hagil_client.cli import main

sys.exit(main())
