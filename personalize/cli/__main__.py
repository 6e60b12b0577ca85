"""``python -m personalize.cli``: the same as the ``personalize`` console script."""

from personalize.cli import main

main()
