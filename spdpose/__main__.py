"""``python -m spdpose``: the command line."""

from spdpose.cli import main

if __name__ == "__main__":
    main()
