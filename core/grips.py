"""Two square torsion grips with backlash (paper Figs. 2, 5, 6).

Contract: each grip is a rigid square socket around one end of the bar — four inner side
faces of finite depth (bottom to mouth) and a bottom face — that holds the bar's end
layers (``grips.depth_layers``); the end layer is also held axially, as a real grip clamps
the square end: the bottom stops it going out, a clamp stops it being pulled in, with the
free play ``axial_gap`` each way. The inner half-width follows from the backlash angle: the
centred bar turns freely by ±backlash before its corner spheres touch.

Contact candidates (issue 16): every particle of the held layers against all four side
faces and the bottom, and every end-layer particle against the clamp — each particle that
can reach a face of its socket, not only those facing it at rest. The axial hold keeps the
held layers inside the socket's depth, so the side faces act on them as the planes of the
contact law; :class:`SocketGuard` checks, while the bar runs, that no other particle
enters a socket and touches a face, and that no held particle presses a side plane beyond
the mouth, where the socket has no wall. The left grip is a 1-DOF rotor on a stiff,
heavily damped torsional element to ground; the right grip is driven.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lattice import Lattice

__all__ = ["socket_half_width", "MAX_BACKLASH", "GripContacts", "contact_candidates", "SocketGuard", "socket_guard", "glued_layers",
           "saint_venant_stiffness", "SAINT_VENANT_BETA", "SIDE_FACES"]

SAINT_VENANT_BETA = 0.1406  # square section: T/θ = β G a⁴ / L


def socket_half_width(half_width: float, backlash: float, radius: float) -> float:
    """Inner half-width w of the socket: ``h (sin φb + cos φb) + r`` (paper Fig. 6).

    A rigid square of particle centres at ±h, turned by φ, reaches ``h (sin φ + cos φ)``
    with its corners; with sphere radius r, contact starts exactly at φ = φb.
    """
    return half_width * (np.sin(backlash) + np.cos(backlash)) + radius


#: Largest backlash a square socket can have [rad], exclusive: the reach ``h (sin φ + cos φ)``
#: of a turned square grows only up to φ = 45°, where its corners point at the faces (h√2).
#: The socket of φb = 45° is the bar's circumscribed square: the bar turns freely for ever
#: (no contact, the schedule never reaches it); the socket of any φb > 45° is the one of
#: 90° − φb, so such an angle names no socket (issue 21: 90° and 360° ran identically, 180°
#: "diverged", 1e6° "completed" with a negative loop energy).
MAX_BACKLASH = np.pi / 4


#: Saint-Venant's τ_max = T/(α a³) for a square a×a bar (at the mid-face)
SAINT_VENANT_ALPHA = 0.208


def first_yield_twist(yield_strain: float, width: float, length: float) -> float:
    """Twist [rad] at which the mid-face of a square a×a bar reaches the shear strain γ_y.

    Saint-Venant: ``T = β G a⁴ θ / L`` and ``τ_max = T/(α a³)``, so ``γ_max = (β/α) a θ / L``.
    """
    return yield_strain * length / (SAINT_VENANT_BETA / SAINT_VENANT_ALPHA * width)


def saint_venant_stiffness(shear_modulus: float, width: float, length: float) -> float:
    """Continuum torsional stiffness T/θ = β G a⁴ / L of a square a×a bar (β ≈ 0.1406)."""
    return SAINT_VENANT_BETA * shear_modulus * width**4 / length


@dataclass(frozen=True)
class GripContacts:
    """Contact candidates, one row per (particle, face).

    ``particle`` (M,) indices; ``grip`` (M,) 0 = left, 1 = right; ``local_normal`` (M, 3)
    outward face normal in the grip frame; ``offset`` (M,) plane offset w (``e·p = w``);
    ``face`` (M,) face labels ('+y', '-y', '+z', '-z', 'bottom', 'clamp'); ``facing`` (M,)
    True where the particle faces that face at rest (an outer particle on its own side, the
    end layer on the bottom): the contacts that can bite from the rest state, the ones the
    explicit stability limit linearises (a particle cannot touch opposite faces at once).
    """

    particle: np.ndarray
    grip: np.ndarray
    local_normal: np.ndarray
    offset: np.ndarray
    face: np.ndarray
    facing: np.ndarray = None

    def __post_init__(self):
        if self.facing is None:
            object.__setattr__(self, "facing", np.ones(len(self.particle), dtype=bool))

    def count(self, grip: int) -> int:
        """Number of distinct particles that can touch grip 0 (left) or 1 (right)."""
        return int(len(np.unique(self.particle[self.grip == grip])))


_SIDES = {"+y": (0, 1.0, 0), "-y": (0, -1.0, 0), "+z": (0, 0, 1.0), "-z": (0, 0, -1.0)}
SIDE_FACES = tuple(_SIDES)  # labels of the four side faces in GripContacts.face


def _held_layers(nx: int, depth_layers: int):
    """(grip, layer indices held, end layer) of the left (0) and the right (1) socket."""
    return ((0, range(depth_layers), 0), (1, range(nx - depth_layers, nx), nx - 1))


def contact_candidates(lattice: Lattice, depth_layers: int, backlash: float, radius: float, axial_gap: float) -> GripContacts:
    """(particle, face) pairs of both grips: every particle that can reach a face of its socket.

    Each particle of the held layers against the four side faces (``facing`` where it is an
    outer particle on that side at rest) and the bottom (``facing`` for the end layer); each
    end-layer particle against the clamp. Planes ``e·p = w`` in the grip frame: side faces at the inner
    half-width :func:`socket_half_width`; the bottom at ``r + axial_gap`` beyond the end
    layer, the clamp at ``r + axial_gap`` on its inner side, so that the end layer moves
    freely by ±axial_gap along the bar before it meets either.
    """
    nx = lattice.shape[0]
    h = lattice.width / 2.0
    w_side = socket_half_width(h, backlash, radius)
    tol = 1e-9 * lattice.spacing
    rows = []
    for grip, layers, end_layer in _held_layers(nx, depth_layers):
        out = -1.0 if grip == 0 else 1.0  # axial direction out of the bar, into the socket bottom
        x_end = 0.0 if grip == 0 else lattice.length
        for i in layers:
            for pid in lattice.layer(i):
                y, z = lattice.positions[pid, 1], lattice.positions[pid, 2]
                for name, n in _SIDES.items():
                    coord = y if n[1] else z
                    sign = n[1] or n[2]
                    rows.append((pid, grip, n, w_side, name, abs(coord - sign * h) < tol))
                # e·p = w: bottom e = out x̂, w = out·x_end + r + gap, for every held particle (a
                # deeper one reaches it only past the end layer, but then it must not pass
                # through); the clamp e = −out x̂ holds the end layer alone
                end = i == end_layer
                rows.append((pid, grip, (out, 0.0, 0.0), out * x_end + radius + axial_gap, "bottom", end))
                if end:
                    rows.append((pid, grip, (-out, 0.0, 0.0), -out * x_end + radius + axial_gap, "clamp", False))
    particle = np.array([r[0] for r in rows], dtype=np.int64)
    return GripContacts(
        particle=particle,
        grip=np.array([r[1] for r in rows], dtype=np.int64),
        local_normal=np.array([r[2] for r in rows], dtype=float).reshape(-1, 3),
        offset=np.array([r[3] for r in rows], dtype=float),
        face=np.array([r[4] for r in rows]),
        facing=np.array([r[5] for r in rows], dtype=bool),
    )


@dataclass(frozen=True)
class SocketGuard:
    """Checks that the sockets' contact candidates still cover what touches a face (issue 16).

    A socket's side faces run from its bottom to its mouth, half a spacing beyond the last
    held layer; the contact law treats them as planes, which is right for the held particles
    while they stay inside. :meth:`breach` finds a particle the candidates miss: one that is
    not held by a socket yet inside it and touching a face (or beyond its bottom), or a held
    one beyond the mouth pressing a side plane where the socket has no wall.

    ``held`` (2, N) bool: particle held by the left / right socket; ``mouth`` (2,) axial depth
    of each mouth from the end layer's rest plane [m]; ``x_end`` (2,) rest x of the end
    layers; ``half_width`` w, ``radius`` r, ``axial_gap`` [m]; ``layer`` (N,) layer index;
    ``centre``, ``half_range`` (N,): each particle's x is on its own side of both mouths
    while ``|x − centre| ≤ half_range`` (the one cheap test of the common case).
    """

    held: np.ndarray
    mouth: np.ndarray
    x_end: np.ndarray
    half_width: float
    radius: float
    axial_gap: float
    layer: np.ndarray
    depth_layers: int
    centre: np.ndarray
    half_range: np.ndarray

    def breach(self, q, theta_L: float, theta_R: float) -> str | None:
        """None, or one line saying which particle touches which face uncovered.

        Parameters
        ----------
        q : ndarray
            Generalised coordinates of a socket model (every particle free, particle-major).
        theta_L, theta_R : float
            Grip angles [rad].
        """
        n = self.held.shape[1]
        x = q[0: 3 * n: 3]
        # the common case first, in ~3 µs (it runs at every control instant): every particle
        # on its own side of both mouths
        if not np.any(np.abs(x - self.centre) > self.half_range):
            return None
        depth = (x - self.x_end[0], self.x_end[1] - x)  # into each socket, from the end layer's rest plane
        inside = (depth[0] < self.mouth[0], depth[1] < self.mouth[1])
        r, w = self.radius, self.half_width
        for g, theta in ((0, theta_L), (1, theta_R)):
            odd = np.flatnonzero(inside[g] != self.held[g])
            if not len(odd):
                continue
            y, z = q[3 * odd + 1], q[3 * odd + 2]
            c, s = np.cos(theta), np.sin(theta)
            yg, zg = c * y + s * z, -s * y + c * z  # in the grip frame
            side = np.maximum(np.abs(yg), np.abs(zg)) + r - w  # deepest side-face penetration
            bottom = -depth[g][odd] - self.axial_gap  # beyond the bottom plane
            name = ("left", "right")[g]
            for k, pid in enumerate(odd):
                layer = int(self.layer[pid])
                if self.held[g][pid] and side[k] > 0.0:
                    return (f"particle {pid} (layer {layer}) presses a side plane of the {name} socket by "
                            f"{side[k] * 1e3:.3g} mm at {(depth[g][pid] - self.mouth[g]) * 1e3:.3g} mm beyond its mouth, "
                            f"where the socket has no wall; raise grips.depth_layers or lower the twist")
                if not self.held[g][pid] and max(side[k], bottom[k]) > 0.0:
                    face = "side face" if side[k] >= bottom[k] else "bottom"
                    return (f"particle {pid} (layer {layer}) entered the {name} socket and penetrates its {face} by "
                            f"{max(side[k], bottom[k]) * 1e3:.3g} mm, but is no contact candidate "
                            f"(grips.depth_layers = {self.depth_layers}: the socket holds {self.depth_layers} layer(s)); "
                            f"raise grips.depth_layers or lower the twist")
        return None


def socket_guard(lattice: Lattice, depth_layers: int, backlash: float, radius: float, axial_gap: float) -> SocketGuard:
    """The :class:`SocketGuard` of the two sockets of :func:`contact_candidates`."""
    nx = lattice.shape[0]
    held = np.zeros((2, lattice.n), dtype=bool)
    layer = np.empty(lattice.n, dtype=np.int64)
    for i in range(nx):
        layer[lattice.layer(i)] = i
    for grip, layers, _ in _held_layers(nx, depth_layers):
        for i in layers:
            held[grip, lattice.layer(i)] = True
    mouth = (depth_layers - 0.5) * lattice.spacing  # half a spacing beyond the last held layer
    x_end = np.array([0.0, lattice.length])
    # x range of each particle that keeps it on its own side of both mouths; "unbounded" is
    # a metre beyond the part (a particle that far off takes the exact, slow path: no harm)
    far = lattice.length + 1.0
    lo, hi = np.full(lattice.n, -far), np.full(lattice.n, far)
    mouth_x = (x_end[0] + mouth, x_end[1] - mouth)
    hi = np.where(held[0], np.minimum(hi, mouth_x[0]), hi)
    lo = np.where(held[0], lo, np.maximum(lo, mouth_x[0]))
    lo = np.where(held[1], np.maximum(lo, mouth_x[1]), lo)
    hi = np.where(held[1], hi, np.minimum(hi, mouth_x[1]))
    return SocketGuard(held=held, mouth=np.array([mouth, mouth]), x_end=x_end,
                       half_width=float(socket_half_width(lattice.width / 2.0, backlash, radius)),
                       radius=float(radius), axial_gap=float(axial_gap), layer=layer, depth_layers=int(depth_layers),
                       centre=0.5 * (lo + hi), half_range=0.5 * (hi - lo))


def glued_layers(lattice: Lattice, depth_layers: int):
    """Particle indices glued to the left and the right grip (the clamped scene)."""
    nx = lattice.shape[0]
    left = np.concatenate([lattice.layer(i) for i in range(depth_layers)])
    right = np.concatenate([lattice.layer(i) for i in range(nx - depth_layers, nx)])
    return left, right
