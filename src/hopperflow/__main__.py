"""``python -m hopperflow`` runs the command line."""
from .cli import main

main()
