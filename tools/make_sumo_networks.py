"""Regenerate the shipped SUMO networks in ``envs/networks/`` with netconvert.

Writes the plain node/edge/route files of :data:`envs.sumo_net.NetworkSpec`'s
default road (``default.nod.xml``, ``default.edg.xml``, ``default.rou.xml``:
curves as edge shapes, friction per lane) and runs ``netconvert`` on them
(``default.net.xml``), then loads the result with ``sumo`` in a subprocess
to check it.  Run: ``python tools/make_sumo_networks.py``.  Edit the spec,
not the XML, to change the road.
"""

from __future__ import annotations

import sys

from envs.sumo_net import NETWORK_DIR, NetworkSpec, build_network, validate_network


def main() -> int:
    spec = NetworkSpec()
    net, rou = build_network(spec, NETWORK_DIR, "default")
    validate_network(net, [rou])
    print(f"wrote {net} and {rou}: {len(spec.sections)} edges, {spec.length_m:g} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
