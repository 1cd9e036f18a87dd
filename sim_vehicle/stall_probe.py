"""`python -m sim_vehicle.stall_probe`, the command line from before the package was grouped by role
(command lines are a contract): the module is now `sim_vehicle.flights.stall_probe`."""

import sys

from sim_vehicle.flights.stall_probe import main

if __name__ == "__main__":
    sys.exit(main())
