"""``python -m racbf.cli``: the same as the ``racbf`` command."""

from racbf.cli.app import main

main()
