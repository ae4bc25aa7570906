"""Integrator back ends behind one interface; :data:`BACKENDS` is the one registry."""
from .base import BACKENDS, OPTIONAL_BACKENDS, Backend, BackendError, Capabilities, Status, get_backend, load_backends, register

load_backends()

__all__ = ["BACKENDS", "OPTIONAL_BACKENDS", "Backend", "BackendError", "Capabilities", "Status", "get_backend", "load_backends",
           "register"]
