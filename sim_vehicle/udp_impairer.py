"""`python -m sim_vehicle.udp_impairer`, the command line from before the package was grouped by role
(command lines are a contract): the module is now `sim_vehicle.links.udp_impairer`."""

import sys

from sim_vehicle.links.udp_impairer import main

if __name__ == "__main__":
    sys.exit(main())
