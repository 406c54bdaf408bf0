"""One module per protocol step kind (see :mod:`fesrun.protocol.kinds`)."""
