"""`python -m cli`: the `aamr` command without its console script."""

from cli.main import main

main()
