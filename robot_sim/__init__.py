"""The offline lab: closed-loop scenarios, the in-process simulation, tracking metrics, plots and
the paper reproduction. Not part of the onboard install (``pip install .[sim]``)."""
