"""CLI sub-commands: argument parsing and one library call each (see `dcl_hil.cli`)."""
