from leafkit.cli import entry

entry()
