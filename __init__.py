"""macromol: the macro-molecule model of the reversed torsion of an AlMg6 bar, with
integrator back ends compared on what their answers cost and whether they can be trusted."""
__version__ = "0.1.0"
