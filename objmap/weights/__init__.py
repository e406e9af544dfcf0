"""The shipped network weights (``<net>.pt``) and their model cards (``<net>.md``); see :mod:`objmap.networks.io`."""
