"""``python -m forgevla_cli`` runs the ``forgevla`` command."""

from forgevla_cli.cli import main

if __name__ == "__main__":
    main()
