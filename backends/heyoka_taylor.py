"""Taylor back end on heyoka (``heyoka``): the high-accuracy reference of the harness.

Contract
--------
Integrates paper eq. (2) — pair law eq. (3) with the STEP envelope (eq. 4 read as STEP on
[2sl, 2l], DESIGN §2), Adams IMPACT contact with regularised Coulomb friction, the left-grip
rotor — with heyoka's adaptive Taylor method (order and step from ``tol``, the one accuracy
knob: absolute on the scaled state of :mod:`.heyoka_model`, displacements in l and velocities
in l/T0). The equations are built symbolically by :mod:`.heyoka_model` from the core's objects
(:class:`~macromol.core.forcelaw.ForceLaw`, :class:`~macromol.core.contact.ContactParameters`,
the grip geometry), with every material, damping, contact, grip and drive value a runtime
``par[]``: a sweep over them, or a second run of the same model, reuses the compiled
integrator (heyoka's in-memory and, from 7.10, on-disk JIT caches).

* ``_prepare`` builds the expressions and JIT-compiles the integrator (compact mode by default);
  the base times it as ``compile_s`` (``build_s`` and ``jit_s`` split it).
* ``_advance(t_end, θ_a, ω)`` is one ``propagate_until`` of the integrator kept alive between
  control instants; the drive ``θ_R(t) = θ_a + ω (t − t_a)`` lives in ``par[]`` and is reset
  only when the rate changes (a mode switch).
* The work integrals (driven work and the four dissipations, ``base.WORK_TERMS``) are ODE
  components, so the energy ledger closes to the tolerance; ``_measure`` returns the compiled
  kernels' ``(Q, aux)`` at the current state (an independent evaluation of the same law).
* Switches (``switches``): ``"events"`` (default) locates every non-smooth point of the law
  with a terminal event that flips a 0/1 flag in ``par[]`` (event function ``(2f − 1) h + η``,
  direction-negative, with a hysteresis band η far below any tolerance); each callback also
  sets the flags of switches crossed at the same instant (heyoka handles one terminal event
  per step, and the symmetric lattice crosses switches in symmetric groups). ``"select"``
  uses heyoka ``select()``, which only looks at the start of a step (kept to measure what
  event location buys). In event mode the flags are checked against the geometry at every
  control instant; a flag found wrong (a switch the events missed) is corrected and counted
  (``missed_switches``, ``max_missed_switch``, :attr:`HeyokaTaylor.missed_log`): never silent.
* Pairs: the core's candidate list (cutoff + skin at rest) is compiled in. At every control
  instant the pairs outside it are searched (k-d tree); one closer than cutoff + skin/2
  rebuilds the integrator with the new pairs (``new_pairs="rebuild"``, counted in
  ``neighbour_rebuilds``, compile time added to ``compile_s``) or stops the run
  (``"stop"``); one already inside the cutoff always stops it (the interval before was wrong).
* Grip contacts: only the core's candidates within ``contact_skin``·l of their faces are compiled
  in (the others, ≥ 1 l away, cost ~7 µs per step each on 16 and exert no force); re-selected at
  control instants, with hysteresis (add within skin/2, drop beyond 2·skin), the state carried
  across the recompile; a left-out candidate found on its face stops the run (DIVERGED).
* Failures raise :class:`~macromol.backends.base.Divergence`: a non-finite state (DIVERGED),
  more than ``max_steps`` steps in one control interval (STEP_TOO_SMALL), a pair that
  entered the cutoff unseen (DIVERGED).

* Elastic-stick friction (``contact.friction_law = "elastic-stick"``, core.stick): the contacts'
  stick displacements are state components (as ζ = ξ/y, :mod:`.heyoka_model`), their switches
  (touch, sign of u̇·ξ, sign of δ̇) events like the others; ζ is set to 0 where the law switches
  on or off (the law's reset at δ = 0). ``stick_state()`` gives ξ [m] for the snapshots, and a
  restart takes it back (``start_stick``). An odd ``contact.stick_exponent`` is refused.

Cost: an explicit method, stability-limited to steps of ~1-4 T0 by the lattice; in sticking
contact the regularised friction's slip stiffness μ Fn / (m v_s) is ~100-200× the lattice's
rate with the default v_s = 1 mm/s, and the step falls to ~1e-8 s. The back end warns once
when that happens, with the rate and a projection of the remaining run time
(docs/heyoka.md has the measurements).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

import heyoka as hy

from .base import Backend, BackendError, Capabilities, Divergence, Ladder, Option, Statistics, Status, register
from .sinks import estimated_duration
from .heyoka_model import BOND_FLAGS, CONTACT_FLAGS, HYSTERESIS, PAIR_FLAGS, STICK_FLAGS, build_system, parameter_values

__all__ = ["HeyokaTaylor", "HeyokaStatistics", "taylor_order"]

#: time (units of T0) during which an event that just fired cannot fire again: heyoka's own
#: estimate is infinite (so it uses 0) where the switch function has zero slope, as at rest
EVENT_COOLDOWN = 1e-8
#: a flag disagreeing with the geometry by more than this (l units, or the switch function's
#: own units) at a control instant counts as a missed switch; smaller ones are round-off
MISSED_THRESHOLD = 1e-10


def taylor_order(tol: float) -> int:
    """heyoka's Taylor order for a tolerance: ⌈−ln(tol)/2⌉ + 1 (8, 12, 15, 19 at 1e-6 … 1e-15)."""
    return int(math.ceil(-math.log(tol) / 2.0)) + 1


def _as_bool(x) -> bool:
    if isinstance(x, str):
        low = x.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(x)
    if isinstance(x, (bool, np.bool_)) or x in (0, 1):
        return bool(x)
    raise ValueError(x)


@dataclass
class HeyokaStatistics(Statistics):
    """The shared counters plus what a Taylor integrator with events has to report.

    ``force_evaluations`` counts Taylor jets (one per step, each ~order× an evaluation of the
    right-hand side) plus the kernels' evaluations for the samples.
    """

    taylor_order: int = 0
    events: int = 0
    missed_switches: int = 0
    max_missed_switch: float = 0.0
    simultaneous_switches: int = 0
    #: recompiles for another set of grip contact candidates (``contact_skin``), and the largest
    #: and the mean set compiled (per Taylor step) against the candidates of the model
    contact_rebuilds: int = 0
    max_contacts_compiled: int = 0
    mean_contacts_compiled: float = 0.0
    contact_candidates: int = 0
    build_s: float = 0.0
    jit_s: float = 0.0
    jit_cache_growth_bytes: int = -1
    min_step_s: float = math.inf
    max_step_s: float = 0.0


class _Toggle:
    """Terminal-event callback: flip one flag of ``par[]``, then catch up the others.

    The event function is ``(2f − 1) h + η`` and the event direction-negative, so it fires
    only when the state has crossed to the other side of the switch. heyoka processes one
    terminal event per step: another switch crossed at the same instant (the lattice is
    symmetric, so symmetric pairs and contacts cross together) would start the next step
    already past its root and never fire, so every callback also sets each flag whose switch
    function is past the switch (:meth:`HeyokaTaylor._catch_up`). The callback returns True:
    the integration goes on from the switch on the new branch.
    """

    __slots__ = ("index", "owner")

    def __init__(self, index, owner):
        self.index, self.owner = index, owner

    def __deepcopy__(self, memo):
        # heyoka deep-copies event callbacks; share this one (it points at the back end)
        return self

    def __call__(self, ta, d_sgn):
        self.owner._on_event(ta, self.index)
        return True


class _CatchUp:
    """The flags after event ``index`` fired: the compiled counterpart of
    ``_flags_from_values(S, S.switch_values(...), flags, use_slope=False, band=0.5)``.

    Every event function g = (2f − 1) h + η of the system, compiled into one heyoka ``cfunc``
    and evaluated at the event's state with the fired flag flipped: a flag whose g is below η/2
    (its switch function past the switch by more than half the band) flips too, as the numpy
    path decides. Gated events (a contact's push/full/slip by its pen flag, the stick law's
    tload/ngrow by touch) read 1 while their gate is off, so a pass that flips a gate is
    followed by one more, with the onsets' starting branches set first (push = 1 at a pen onset:
    raw/(k δ^e) → 1 as δ → 0; tload = 1 at a touch onset: ζ = 0 there, the slip loads the new
    spring) for the gates caught up, not for the one that fired — as the numpy path does, which
    takes the fired flag's flip as the flags it starts from. Why: in the elastic-stick law's ring-downs (a contact vibrating at ~280 kHz after
    a drive reversal, every sign change of δ̇ and u̇·ξ an event, ~0.8 events per step) the numpy
    switch functions cost ~0.2 ms per event, ~40 % of a Taylor step on 16; this costs ~30 µs.
    """

    def __init__(self, S, flag_of_event):
        t0 = time.perf_counter()
        self.cf = hy.cfunc([expr for expr, _, _ in S.events], vars=[var for var, _ in S.sys], compact_mode=True)
        self.compile_s = time.perf_counter() - t0
        self.flag = np.asarray(flag_of_event, dtype=np.int64)
        self.half_band = 0.5 * np.array([HYSTERESIS[kind] for _, kind, _ in S.events])
        kinds = [kind for _, kind, _ in S.events]
        idx = [i for _, _, i in S.events]
        # gate flag → the flags set to their onset branch when it turns on
        self.onset = {}
        for e, (kind, c) in enumerate(zip(kinds, idx)):
            if kind == "push":
                self.onset.setdefault(S.contact_flag_index(c, "pen"), []).append(self.flag[e])
            elif kind == "tload":
                self.onset.setdefault(S.stick_flag_index(c, "touch"), []).append(self.flag[e])

    def __call__(self, state, pars, tau, index):
        flags = np.array(pars)
        flags[index] = 1.0 - flags[index]
        for _ in range(4):  # a gate flipped in one pass opens its gated events for the next
            g = self.cf(np.asarray(state), pars=flags, time=tau)
            past = np.nonzero(g < self.half_band)[0]
            fl = self.flag[past]
            fl = fl[fl != index]  # the switch that fired sits on its root: keep its flip
            if not len(fl):
                break
            flags[fl] = 1.0 - flags[fl]
            self._onsets(flags, fl, index)
        return flags

    def _onsets(self, flags, flipped, index):
        for f in flipped:
            if flags[f] > 0.5:
                for g in self.onset.get(int(f), ()):
                    if g != index:
                        flags[g] = 1.0


def _flags_from_values(S, sv, pars, use_slope: bool = True, band: float = 1.0):
    """Flag values that agree with the geometry: h > 0 → 1, h < 0 → 0, and inside the
    hysteresis band |h| ≤ band·η the flag as it is (either branch is right there).

    A contact that starts to penetrate gets its gated flags from its switch functions, as
    they are at the onset: push (raw/(k δ^e) → 1 as δ → 0), full = 0, slip from its speed.
    """
    P = len(S.pairs)
    f = np.array(pars, copy=True)
    if S.switches != "events":
        return f

    def put(start, step, count, h, kind, old):
        keep = np.abs(h) <= band * HYSTERESIS[kind]
        f[start: start + step * count: step] = np.where(keep, old, h > 0.0).astype(float)

    pf = S.par["pair_flags"]
    put(pf, 2, P, sv["inside"], "inside", f[pf: pf + 2 * P: 2])
    put(pf + 1, 2, P, sv["envelope"], "envelope", f[pf + 1: pf + 2 * P: 2])
    nb = len(sv.get("load", ()))
    if nb:
        put(S.par["bond_flags"], 1, nb, sv["load"], "load", f[S.par["bond_flags"]: S.par["bond_flags"] + nb])
    nc = len(sv["pen"])
    if nc and S.has_stick:
        # touch from δ; tload and ngrow are gated by it. At an onset ζ = 0 (u̇·ζ = 0, inside the
        # band): the slip loads the new stick spring from the start, so tload starts at 1
        sf = S.par["stick_flags"]
        on_old = np.asarray(pars[sf: sf + 3 * nc: 3]) > 0.5
        for m, kind in enumerate(STICK_FLAGS):
            old = np.asarray(pars[sf + m: sf + 3 * nc: 3], dtype=float)
            if kind == "tload":
                old = np.where(on_old, old, 1.0)
            put(sf + m, 3, nc, sv[kind], kind, old)
    if nc:
        cf = S.par["contact_flags"]
        old_pen = f[cf: cf + 4 * nc: 4].copy()
        if use_slope:
            # on the face within the band (a scene that starts at contact onset): the
            # particle is pressing in when δ̇ > 0
            on_face = np.abs(sv["pen"]) <= band * HYSTERESIS["pen"]
            old_pen = np.where(on_face, sv["delta_dot"] > 0.0, old_pen > 0.5).astype(float)
        put(cf, 4, nc, sv["pen"], "pen", old_pen)
        onset = (f[cf: cf + 4 * nc: 4] > 0.5) & ~(np.asarray(pars[cf: cf + 4 * nc: 4]) > 0.5)
        for m, kind in enumerate(CONTACT_FLAGS[1:], start=1):
            if kind == "slip" and S.has_stick:
                continue  # no regularised friction with the elastic-stick law: the flag enters nothing
            old = np.asarray(pars[cf + m: cf + 4 * nc: 4], dtype=float)
            if kind == "push":
                old = np.where(onset, 1.0, old)  # raw grows from 0 with the penetration
            put(cf + m, 4, nc, sv[kind], kind, old)
    return f


@register
class HeyokaTaylor(Backend):
    """heyoka adaptive Taylor integrator with event-located switches (see the module docstring)."""

    name = "heyoka"
    # order at the default tol; the actual order follows tol (taylor_order, stats.taylor_order)
    capabilities = Capabilities(kind="taylor", order=15, adaptive=True, native_events=True, uses_jacobian=False, knob="tol")
    colour, marker = "#e377c2", "X"
    verify_ladder = Ladder("tol", (1e-6, 1e-9, 1e-12))
    work_precision_ladder = Ladder("tol", (1e-6, 1e-9, 1e-13))
    options = {
        "tol": Option(1e-12, lambda x: 1e-16 <= x < 1, "a number in [1e-16, 1)",
                      "heyoka tolerance (absolute on the scaled state: displacements in l, velocities in l/T0); sets order and step"),
        "switches": Option("events", lambda s: s in ("events", "select"), "'events' or 'select'",
                           "non-smooth points of the law: located by terminal events, or heyoka select() (start-of-step branch)", convert=str),
        "compact_mode": Option(True, lambda b: isinstance(b, bool), "true or false",
                               "heyoka compact mode (the default mode compiles for minutes even at 16 particles)", convert=_as_bool),
        "parjit": Option(True, lambda b: isinstance(b, bool), "true or false", "parallel JIT compilation (compact mode)", convert=_as_bool),
        "high_accuracy": Option(False, lambda b: isinstance(b, bool), "true or false",
                                "heyoka high-accuracy mode (compensated sums), for tol near machine precision", convert=_as_bool),
        "slip_eps": Option(1e-6, lambda x: 0 <= x <= 1e-2, "a number in [0, 0.01]",
                           "slip-speed regularisation ε_v / v_s (keeps the |v_t| Taylor recurrence finite at zero slip)"),
        "new_pairs": Option("rebuild", lambda s: s in ("rebuild", "stop"), "'rebuild' or 'stop'",
                            "a pair outside the compiled list nearing the cutoff: recompile with it, or stop", convert=str),
        "max_steps": Option(500_000, lambda n: n >= 1, "an integer ≥ 1",
                            "Taylor steps allowed in one control interval before the run stops", convert=int),
        "contact_skin": Option(0.02, lambda x: x > 0, "a number > 0 (units of l; e.g. 1e9 compiles every candidate)",
                               "grip contact candidates compiled in: those within contact_skin·l of their face, "
                               "re-selected at control instants (1e9: every candidate, always)"),
    }

    def __init__(self, model, **options):
        if getattr(model.law, "plastic_classes", ()):
            # every tooth edge of the staircase is a switch of the law (C¹, not C²) that a Taylor
            # step must not cross unseen (DESIGN §4: select() misses switches silently); locating
            # them needs a tooth index per pair as an event-driven parameter, which is not built
            raise BackendError(
                "heyoka does not run material.law = 'staircase' (its tooth edges need one located event "
                "per pair and tooth, not built): allowed: material.law = 'paper', or another back end "
                "(numba-hht, numba-explicit, scipy-*)")
        bonds = getattr(model, "bonds", None)
        if bonds is not None and bonds.exponent != 2 * round(0.5 * bonds.exponent):
            # |e/e_y|ⁿ is built as a product of squares: heyoka's pow() recurrence divides by
            # its base, which is zero at rest
            raise BackendError(f"heyoka runs material.law = 'slider' with an even integer material.slip_exponent only "
                               f"(now {bonds.exponent:g}); allowed: 2, 4, 6, 8, … (or another back end)")
        con = getattr(model, "contact", None)
        if con is not None and getattr(con, "has_stick", False) and len(model.contacts.particle):
            n = con.stick_exponent
            if n != 2 * round(0.5 * n):
                # (|ξ|/y)ⁿ and |ξ|^(n−2) are built as products of squares: heyoka's pow() recurrence
                # divides by its base, and |ξ| passes through zero at every onset and reversal
                raise BackendError(f"heyoka runs contact.friction_law = 'elastic-stick' with an even integer "
                                   f"contact.stick_exponent only (now {n:g}); allowed: 2, 4, 6, 8, … (or another back end)")
            if not con.friction > 0:
                raise BackendError(f"contact.friction = {con.friction:g} is not allowed with contact.friction_law = "
                                   f"'elastic-stick' in heyoka: the stick cap y = μ δ/(κ e) is zero; allowed: > 0")
        super().__init__(model, **options)
        self.stats = HeyokaStatistics()
        self.stats.taylor_order = taylor_order(self.opts["tol"])
        self.n_events = 0
        #: (t, flag, |h|) of the first missed switches found at control instants
        self.missed_log = []

    # ---- compile -------------------------------------------------------------------------
    def _prepare(self):
        from .kernels import CompiledModel

        m = self.model
        self.cm = CompiledModel(m)  # the kernels for _measure (numba compile or cache load)
        if self.cm.has_slip:
            self.cm.args.sl_ode[0] = 1  # the kernels take λ from this back end's state
        if getattr(self.cm, "has_stick", False):
            self.cm.args.fr_ode[0] = 1  # and ξ (ODE form: no step history of their own)
        self.stats.contact_candidates = len(m.contacts.particle)
        self._contact_steps = 0.0  # Σ steps × contacts compiled (the mean's numerator)
        q0, v0 = m.initial_state()
        self._compile(np.asarray(m.pairs, dtype=np.int64), self._contacts_near(q0, 0.0))

    def _compile(self, pairs, contacts):
        """Build the system for a pair list and a set of grip contact candidates (indices into
        ``model.contacts``) and JIT it; sets self.system, self.ta, self.pars0."""
        t0 = time.perf_counter()
        S = build_system(self.model, pairs, self.opts["switches"], contacts=contacts)
        pars = parameter_values(self.model, S, self.opts["slip_eps"])
        events, flag_of_event = [], []
        down = hy.event_direction.negative
        for expr, kind, idx in S.events:
            if kind in PAIR_FLAGS:
                cb = _Toggle(S.pair_flag_index(idx, kind), self)
            elif kind in BOND_FLAGS:
                cb = _Toggle(S.bond_flag_index(idx, kind), self)
            elif kind in STICK_FLAGS:
                cb = _Toggle(S.stick_flag_index(idx, kind), self)
            else:
                cb = _Toggle(S.contact_flag_index(idx, kind), self)
            events.append(hy.t_event(expr, callback=cb, direction=down, cooldown=EVENT_COOLDOWN))
            flag_of_event.append(cb.index)
        t1 = time.perf_counter()
        cache0 = _diskcache_size()
        q0, v0 = self.model.initial_state()
        ta = hy.taylor_adaptive(S.sys, S.to_state(q0, v0, np.zeros(5)), pars=pars[:S.n_pars_used], tol=self.opts["tol"],
                                high_accuracy=self.opts["high_accuracy"], compact_mode=self.opts["compact_mode"],
                                parjit=self.opts["parjit"], t_events=events)
        t2 = time.perf_counter()
        cache1 = _diskcache_size()
        self.stats.build_s += t1 - t0
        self.stats.jit_s += t2 - t1
        if cache0 >= 0 and cache1 >= 0:
            growth = cache1 - cache0
            self.stats.jit_cache_growth_bytes = growth if self.stats.jit_cache_growth_bytes < 0 else self.stats.jit_cache_growth_bytes + growth
        self.stats.taylor_order = int(ta.order)
        self.system, self.ta, self.pars0 = S, ta, pars
        self._catch_up = _CatchUp(S, flag_of_event) if events else None
        self.stats.build_s += self._catch_up.compile_s if events else 0.0
        N = self.model.lattice.n
        self._pair_codes = np.sort(pairs[:, 0] * N + pairs[:, 1])
        self._contact_index = S.contact_index
        self.stats.max_contacts_compiled = max(self.stats.max_contacts_compiled, len(S.contact_index))

    # ---- state ---------------------------------------------------------------------------
    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = np.array(q, dtype=float), np.array(v, dtype=float), float(t)
        self.work = np.zeros(5)
        start_xi = getattr(self, "start_stick", None) if self._model_has_stick else None
        if start_xi is not None:
            start_xi = np.asarray(start_xi, dtype=float).reshape(-1, 2)
        # the contact candidates near their faces at this start (a restart's state is not the
        # rest lattice _prepare compiled for), and any that carries a stick displacement
        carrying = () if start_xi is None else np.nonzero(np.any(start_xi != 0.0, axis=1))[0]
        want = self._contacts_near(self.q, theta, also=carrying)
        if not np.array_equal(want, self._contact_index):
            t0 = time.perf_counter()
            self._compile(self._pair_codes_to_pairs(), want)
            self.stats.compile_s += time.perf_counter() - t0
        S, ta = self.system, self.ta
        # slider law: the bonds' slip from a restart's snapshot, else zero; elastic-stick law:
        # the contacts' ξ from a restart's snapshot (run() checks it is there), else zero
        ta.state[:] = S.to_state(self.q, self.v, self.work, getattr(self, "start_slip", None))
        ta.time = self.t / S.T0
        pars = ta.pars
        pars[:] = self.pars0[: len(pars)]
        P = S.par
        pars[P["theta_a"]], pars[P["omega"]], pars[P["tau_a"]] = theta, 0.0, ta.time
        if S.n_stick and start_xi is not None:
            st = np.array(ta.state)
            S.set_stick(st, pars, ta.time, start_xi[S.contact_index])  # ζ = ξ / y at the start's δ
            ta.state[:] = st
        self._omega = 0.0
        self._short_intervals, self._warned, self._wall0 = 0, False, time.perf_counter()
        self._sync_flags(count=False, reset=False)
        if S.events:
            ta.reset_cooldowns()

    def _sync_flags(self, count: bool, reset: bool = True):
        """Set every flag to the branch the geometry says; count disagreements beyond round-off.

        Only flags that enter the right-hand side are compared: a pair's envelope flag while it
        is inside the cutoff, a contact's push/full/slip flags while it penetrates. ``reset``:
        zero the stick ξ of a contact whose penetration flag changes (not where the flags are
        being set up from zero on a state that carries its ξ: a start, a rebuild).
        """
        S, ta = self.system, self.ta
        if S.switches != "events":
            return
        pars = ta.pars
        sv = S.switch_values(ta.state, pars, ta.time)
        lo = S.par["pair_flags"]
        old = np.array(pars[lo:])
        new = _flags_from_values(S, sv, pars, use_slope=not count)[lo:]
        if count:
            live = _live_mask(S, new)
            wrong = np.nonzero((new != old) & live)[0]
            if len(wrong):
                # how far past the switch each wrong flag was (the size of the error it caused)
                miss = np.abs(_switch_array(S, sv)[wrong])
                real = miss > MISSED_THRESHOLD
                self.stats.missed_switches += int(np.sum(real))
                if np.any(real):
                    self.stats.max_missed_switch = max(self.stats.max_missed_switch, float(miss.max()))
                # keep the first few for diagnosis: (t, which flag, how far past its switch)
                for w, g in zip(wrong[real], miss[real]):
                    if len(self.missed_log) < 100:
                        self.missed_log.append((self.t, _flag_name(S, int(w)), float(g)))
        if reset:
            self._reset_stick(pars, new, lo)
        pars[lo:] = new

    def _on_event(self, ta, index):
        """An event callback: flip flag ``index``, then set every other flag whose switch
        function is past its switch by more than half the band (see :class:`_Toggle`)."""
        S = self.system
        pars = ta.pars
        self.n_events += 1
        lo = S.par["pair_flags"]
        new = self._catch_up(ta.state, pars, ta.time, index)
        self.stats.simultaneous_switches += int(np.count_nonzero(new[lo:] != pars[lo:])) - 1
        self._reset_stick(pars, new[lo:], lo)
        pars[lo:] = new[lo:]

    def _reset_stick(self, pars, new, lo):
        """Elastic-stick law: ζ = 0 for every contact whose touch flag changes (``new`` are the
        flags from index ``lo`` on, ``pars`` the integrator's before the change).

        The law resets the history at δ = 0 (core.stick: ξ̇ = 0 off the face, a new contact starts
        in stick from ξ = 0); heyoka switches it at δ = η (off) and 3η (on), η = 1e-13 l, where
        |ξ| ≤ y = μδ/(κe) ~ 1e-13 l and μ Fn_el ~ 1e-20 of the bite's: the reset moves no force
        and no energy that the ledger could see.
        """
        S = self.system
        if not S.n_stick:
            return
        sf = S.par["stick_flags"]
        nc = len(S.contacts.particle)
        before = np.asarray(pars[sf: sf + 3 * nc: 3]) > 0.5
        after = np.asarray(new[sf - lo: sf - lo + 3 * nc: 3]) > 0.5
        flipped = np.nonzero(before != after)[0]
        if len(flipped):
            st = self.ta.state
            a = S.stick_slice.start
            for c in flipped:
                st[a + 2 * c: a + 2 * c + 2] = 0.0

    def slip_state(self):
        S = self.system
        return np.array(self.ta.state[S.slip_slice]) if S.n_bonds else None

    def stick_state(self):
        """Elastic-stick law: the contacts' stick displacements ξ (M, 2) [m] on the face-plane bases
        ``core.stick.tangent_basis`` (a copy; zero for the candidates not compiled in, which are off
        their faces), or None for the other friction laws."""
        if not self._model_has_stick:
            return None
        ta, S = self.ta, self.system
        xi = np.zeros((self.stats.contact_candidates, 2))
        if S.n_stick:
            xi[S.contact_index] = S.stick_from_state(ta.state, ta.pars, ta.time)
        return xi

    @property
    def _model_has_stick(self) -> bool:
        return bool(getattr(self.cm, "has_stick", False))

    def _measure(self, theta, omega):
        S = self.system
        if self._model_has_stick:
            # the kernels in ODE form at the integrator's ξ = y ζ: the stick force and torque,
            # ½ k_t |ξ|² in U_contact, D_t in the friction rate
            self.cm.args.fr_xi1[:] = self.stick_state()
        if S.n_bonds:
            self.cm.args.sl_lam1[:] = self.ta.state[S.slip_slice]
        Q, aux = self.cm.forces(self.q, self.v, theta, omega)
        self.stats.force_evaluations += 1
        return Q, aux

    # ---- stepping ------------------------------------------------------------------------
    def _advance(self, t_end, theta_a, omega):
        S, ta = self.system, self.ta
        P = S.par
        pars = ta.pars
        tau = ta.time
        t_a = self.t
        th_now = pars[P["theta_a"]] + pars[P["omega"]] * (tau - pars[P["tau_a"]])
        if omega != self._omega or abs(theta_a - th_now) > 1e-12 * max(1.0, abs(theta_a)):
            # a mode switch: the drive rate jumps, and with it δ̇ and the slip at the right grip
            pars[P["theta_a"]], pars[P["omega"]], pars[P["tau_a"]] = theta_a, omega * S.T0, tau
            self._omega = omega
            self._sync_flags(count=False)
        if S.sentinel:
            # keep it at zero: only its derivatives matter, and a large value would loosen
            # heyoka's (relative above 1) tolerance for the whole state
            ta.state[S.sentinel_index] = 0.0
        n_ev0 = self.n_events
        res = ta.propagate_until(t_end / S.T0, max_steps=self.opts["max_steps"])
        outcome, min_h, max_h, nsteps = res[0], res[1], res[2], int(res[3])
        st = self.stats
        st.steps += nsteps
        st.force_evaluations += nsteps
        st.events = self.n_events
        if nsteps and math.isfinite(min_h):
            st.min_step_s = min(st.min_step_s, float(min_h) * S.T0)
            st.max_step_s = max(st.max_step_s, float(max_h) * S.T0)
        if outcome != hy.taylor_outcome.time_limit:
            t_reached = float(ta.time) * S.T0
            self._copy_state(t_reached)
            if outcome == hy.taylor_outcome.err_nf_state:
                raise Divergence(Status.DIVERGED, t_reached, "Taylor state became non-finite",
                                 f"after {nsteps} steps and {self.n_events - n_ev0} events of this control interval")
            if outcome == hy.taylor_outcome.step_limit:
                raise Divergence(Status.STEP_TOO_SMALL, t_reached, "Taylor step",
                                 f"{nsteps} steps in one control interval (max_steps), smallest {float(min_h) * S.T0:.3g} s; "
                                 f"raise max_steps or loosen tol")
            raise Divergence(Status.DIVERGED, t_reached, "Taylor integration", f"unexpected outcome {outcome}")
        self._contact_steps += nsteps * len(self._contact_index)
        st.mean_contacts_compiled = self._contact_steps / max(st.steps, 1)
        self._copy_state(t_end)
        self._sync_flags(count=True)
        self._check_pairs(theta_a + omega * (t_end - t_a))
        self._check_contacts(theta_a + omega * (t_end - t_a))
        self._watch_step(nsteps, t_end - t_a)

    def _watch_step(self, nsteps, dt):
        """Warn once when steps stay far below the lattice's: stiff friction (explicit method)."""
        S = self.system
        short = nsteps > 0 and dt / nsteps < 0.2 * S.T0  # lattice-limited steps are ~2-4 T0
        self._short_intervals = self._short_intervals + 1 if short else 0
        if self._short_intervals != 5 or self._warned:
            return
        self._warned = True
        import warnings

        rate = S.friction_stiffness(self.ta.state, self.ta.pars, self.ta.time) / S.T0
        h = dt / nsteps
        wall_per_step = (time.perf_counter() - self._wall0) / max(self.stats.steps, 1)
        todo = max(estimated_duration(self.model) - self.t, 0.0)
        eta_h = todo / h * wall_per_step / 3600.0
        if S.has_stick:
            why = "(the elastic-stick law: contact onsets and losses, where its r = δ̇/δ is singular, or a fast transient)"
        else:
            why = (f"the regularised friction's slip stiffness μ Fn/(m v_s) reaches {rate:.3g} 1/s against the lattice's "
                   f"{1.0 / S.T0:.3g} 1/s, and an explicit Taylor step must stay below ~order/rate"
                   if rate * S.T0 > 10.0 else "(not friction: contact onsets or a fast transient)")
        hint = ("An implicit back end (numba-hht) avoids it." if S.has_stick else
                "A larger contact.stiction_velocity_mm_s (less stiff friction), contact.friction_law = 'elastic-stick', "
                "or an implicit back end (numba-hht) avoids it.")
        warnings.warn(f"heyoka: Taylor steps of {h:.3g} s for 5 control intervals at t = {self.t:.4g} s, "
                      f"{S.T0 / h:.0f}× below the lattice's; {why}. At this rate the rest of the schedule "
                      f"(~{todo:.3g} s simulated) needs ~{eta_h:.3g} h. {hint}", RuntimeWarning, stacklevel=2)

    def _copy_state(self, t):
        self.q, self.v, self.work = self.system.from_state(self.ta.state)
        self.t = t

    # ---- the compiled pair list --------------------------------------------------------------
    def _check_pairs(self, theta):
        """Stop or rebuild when a pair outside the compiled list nears the cutoff (never silent)."""
        from scipy.spatial import cKDTree

        m = self.model
        law = m.law
        N = m.lattice.n
        pos = self.cm.positions(self.q, theta)
        reach = law.cutoff + 0.5 * m.skin
        close = cKDTree(pos).query_pairs(reach, output_type="ndarray")
        if len(close) == 0:
            return
        close = np.sort(close.astype(np.int64), axis=1)
        new = ~np.isin(close[:, 0] * N + close[:, 1], self._pair_codes)
        if not np.any(new):
            return
        nj, nk = close[new, 0], close[new, 1]
        d = np.linalg.norm(pos[nj] - pos[nk], axis=1)
        i = int(np.argmin(d))
        l = law.spacing
        what = f"pair ({nj[i]}, {nk[i]}), not in the compiled list, is {d[i] / l:.4f} l apart (cutoff {law.interaction_range} l)"
        if d[i] < law.cutoff:
            raise Divergence(Status.DIVERGED, self.t, "pair list",
                             f"{what}: it interacted unseen; raise numerics.pair_skin")
        if self.opts["new_pairs"] == "stop":
            raise Divergence(Status.DIVERGED, self.t, "pair list",
                             f"{what}, within cutoff + skin/2; rerun with new_pairs=rebuild or a larger numerics.pair_skin")
        self._rebuild(pos)

    def _rebuild(self, pos):
        """Recompile with the pairs within cutoff + skin now (plus the old ones), keep the state."""
        from scipy.spatial import cKDTree

        m = self.model
        N = m.lattice.n
        near = np.sort(cKDTree(pos).query_pairs(m.law.cutoff + m.skin, output_type="ndarray").astype(np.int64), axis=1)
        codes = np.union1d(self._pair_codes, near[:, 0] * N + near[:, 1])
        pairs = np.stack([codes // N, codes % N], axis=1)
        self._recompile(pairs, self._contact_index)
        self.stats.neighbour_rebuilds += 1

    def _pair_codes_to_pairs(self):
        N = self.model.lattice.n
        return np.stack([self._pair_codes // N, self._pair_codes % N], axis=1)

    def _recompile(self, pairs, contacts):
        """Recompile with another pair list or set of contact candidates and carry the state over:
        positions, velocities, work integrals and the slider's λ as they are, the stick law's ξ
        per contact candidate (ζ re-scaled on the new layout), the drive's parameters; the flags
        from the geometry, as at a start (the sentinel, meaningless, restarts at 0)."""
        old_S, old_ta = self.system, self.ta
        tau, pars_old = old_ta.time, np.array(old_ta.pars)
        q, v, work = old_S.from_state(np.asarray(old_ta.state))
        slip = np.array(old_ta.state[old_S.slip_slice]) if old_S.n_bonds else None
        xi = self.stick_state()
        t0 = time.perf_counter()
        self._compile(pairs, contacts)
        self.stats.compile_s += time.perf_counter() - t0
        S, ta = self.system, self.ta
        state = S.to_state(q, v, work, slip)
        pars = np.array(self.pars0[: len(ta.pars)])
        # the drive is the one runtime state in par[] (the constants are the new system's: an
        # old system that used fewer of them, e.g. no contact compiled in, has zeros there)
        for name in ("theta_a", "omega", "tau_a"):
            pars[S.par[name]] = pars_old[old_S.par[name]]
        ta.pars[:] = pars
        if S.n_stick:
            S.set_stick(state, ta.pars, tau, xi[S.contact_index])
        ta.state[:] = state
        ta.time = tau
        self._sync_flags(count=False, reset=False)
        if S.events:
            ta.reset_cooldowns()

    # ---- the compiled grip contact candidates ------------------------------------------------
    def _contact_penetrations(self, q, theta):
        """δ [m] of every grip contact candidate of the model at (q, θ_R) (core.contact's δ = e·p + r − w
        in the grip's frame; the left grip's angle from q)."""
        from ..core.stick import grip_frame

        m = self.model
        c = m.contacts
        if not len(c.particle):
            return np.zeros(0)
        pos = self.cm.positions(q, theta)[c.particle]
        th = np.where(c.grip == 0, m.left_angle(q), theta)
        local, _ = grip_frame(pos, np.zeros_like(pos), th, 0.0)
        return np.einsum("ij,ij->i", c.local_normal, local) + m.contact.radius - c.offset

    def _contacts_near(self, q, theta, also=()):
        """Indices of the candidates within contact_skin·l of their faces (plus ``also``)."""
        n = len(self.model.contacts.particle)
        skin = self.opts["contact_skin"]
        if not math.isfinite(skin) or n == 0:
            return np.arange(n, dtype=np.int64)
        delta = self._contact_penetrations(q, theta)
        near = delta > -skin * self.model.lattice.spacing
        near[np.asarray(also, dtype=np.int64)] = True
        return np.nonzero(near)[0].astype(np.int64)

    def _check_contacts(self, theta):
        """At a control instant: compile in the candidates that came within contact_skin/2·l of their
        faces, drop those beyond 2·contact_skin·l (hysteresis: a contact near the threshold is not
        recompiled at every instant); a candidate left out found on its face stops the run (it
        acted unseen: never silent)."""
        n = len(self.model.contacts.particle)
        skin = self.opts["contact_skin"]
        if not math.isfinite(skin) or n == 0:
            return
        l = self.model.lattice.spacing
        delta = self._contact_penetrations(self.q, theta)
        compiled = np.zeros(n, bool)
        compiled[self._contact_index] = True
        outside = ~compiled
        if np.any(outside & (delta >= 0.0)):
            c = int(np.argmax(np.where(outside, delta, -np.inf)))
            cts = self.model.contacts
            raise Divergence(Status.DIVERGED, self.t, "contact list",
                             f"grip contact candidate {c} (particle {cts.particle[c]}, face {cts.face[c]}), not compiled in, "
                             f"penetrates its face by {delta[c] / l:.3g} l: it acted unseen; raise the heyoka option contact_skin "
                             f"(now {skin:g})")
        add = outside & (delta > -0.5 * skin * l)
        drop = compiled & (delta < -2.0 * skin * l)
        if not (np.any(add) or np.any(drop)):
            return
        keep = (compiled & ~drop) | (delta > -skin * l)
        self._recompile(self._pair_codes_to_pairs(), np.nonzero(keep)[0].astype(np.int64))
        self.stats.contact_rebuilds += 1


def _flag_name(S, w):
    P = len(S.pairs)
    if w < 2 * P:
        return f"pair {w // 2} {PAIR_FLAGS[w % 2]}"
    w -= 2 * P
    nc = len(S.contacts.particle)
    if w < 4 * nc:
        return f"contact {w // 4} {CONTACT_FLAGS[w % 4]}"
    w -= 4 * nc
    if w < S.n_bonds:
        return f"bond {w} load"
    w -= S.n_bonds
    return f"contact {w // 3} {STICK_FLAGS[w % 3]}"


def _live_mask(S, flags):
    """Which flags (from the pair flags on) enter the right-hand side with these flag values."""
    P = len(S.pairs)
    live = np.ones(len(flags), bool)
    live[1: 2 * P: 2] = flags[0: 2 * P: 2] > 0.5  # envelope: only inside the cutoff
    nc = len(S.contacts.particle)
    pen = flags[2 * P: 2 * P + 4 * nc: 4] > 0.5
    for m in (1, 2, 3):  # push, full, slip: only while penetrating
        live[2 * P + m: 2 * P + 4 * nc: 4] = pen
    if S.has_stick:
        live[2 * P + 3: 2 * P + 4 * nc: 4] = False  # slip: no regularised friction with the stick law
        a = 2 * P + 4 * nc + S.n_bonds
        on = flags[a: a + 3 * nc: 3] > 0.5
        for m in (1, 2):  # tload, ngrow: only while the law is on (touch)
            live[a + m: a + 3 * nc: 3] = on
    return live


def _switch_array(S, sv):
    """The switch functions in flag order (pairs: inside, envelope; contacts: pen, push, full, slip)."""
    P = len(S.pairs)
    nc = len(sv["pen"])
    ns = 3 * nc if S.has_stick else 0
    out = np.empty(2 * P + 4 * nc + S.n_bonds + ns)
    out[0: 2 * P: 2] = sv["inside"]
    out[1: 2 * P: 2] = sv["envelope"]
    for m, name in enumerate(CONTACT_FLAGS):
        out[2 * P + m: 2 * P + 4 * nc: 4] = sv[name]
    a = 2 * P + 4 * nc
    out[a: a + S.n_bonds] = sv["load"]
    for m, name in enumerate(STICK_FLAGS):
        out[a + S.n_bonds + m: a + S.n_bonds + ns: 3] = sv[name]
    return out


def _diskcache_size() -> int:
    try:
        return int(hy.llvm_state.get_diskcache_size()) if hy.llvm_state.get_diskcache_enabled() else -1
    except AttributeError:  # heyoka < 7.10: no on-disk cache
        return -1
