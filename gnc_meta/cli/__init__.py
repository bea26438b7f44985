"""The gnc-meta command line: main.py builds the app from the command modules."""
