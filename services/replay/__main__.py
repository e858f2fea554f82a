"""`python -m services.replay ...` is `vtt replay ...`."""

import sys

from services.cli import main

if __name__ == "__main__":
    sys.exit(main(["replay", *sys.argv[1:]]))
