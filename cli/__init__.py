"""Command-line entry points (installed as the package ``bite_cli``): ``bite`` and ``bite-agent``."""
