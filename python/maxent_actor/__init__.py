"""maxent's Python actor (see README.md): `codec` (the wire bytes), `sign` (the
learner's signatures), `policy` (acting in numpy), `envs` (making and checking
the env against the run's spec), `actor` (the zenoh actor), `cli`.
Importing the package imports none of them."""
__version__ = "0.1.0"
