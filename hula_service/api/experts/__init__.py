"""Human experts: the help requests a step opens, settling them on the clock, and waking the
handlers that wait on them."""
