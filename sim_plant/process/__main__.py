"""``python -m sim_plant.process``: the same program as ``ams-plant``."""

from sim_plant.process.cli import main

if __name__ == "__main__":  # importing the module (a package walk) runs nothing
    raise SystemExit(main())
