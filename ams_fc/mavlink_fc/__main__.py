"""``python -m ams_fc.mavlink_fc``: the FC without the boot beacon (``ams-fc`` has it)."""

from ams_fc.mavlink_fc.cli import main

if __name__ == "__main__":  # importing the module (a package walk) runs nothing
    raise SystemExit(main())
