"""``python -m hybrid``: the command line, as the ``hybrid`` script."""

from hybrid.cli.main import main

if __name__ == "__main__":
    main()
