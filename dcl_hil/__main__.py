"""`python -m dcl_hil` is the `dcl-hil` command."""

from dcl_hil.cli import main

raise SystemExit(main())
