"""The controller as a real robot runs it: the controller object a robot's own loop calls and the
sampled-data loop (to come). The controller object imports only ``core`` and ``signals``."""
