"""``python -m sbw_eval.cli``: the ``sbw-eval`` command."""

from sbw_eval.cli.app import main

if __name__ == "__main__":
    raise SystemExit(main())
