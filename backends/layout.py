"""Layout of the auxiliary output vector every force kernel fills (reference and compiled).

Index names are the keys of :data:`AUX`; the order is the kernels' contract. This is its one
declaration: the compiled kernels (:mod:`macromol.backends.kernels`) read the index constants
``AUX_*`` below as compile-time integers, the reference (:mod:`macromol.backends.reference`),
the run loop and the back ends index by name through :data:`AUX`.
"""
AUX_NAMES = (
    "torque", "drive_torque", "contact_torque_left", "contact_torque_right",
    "U_pair", "U_contact", "U_spring", "U_gravity", "KE",
    "driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate",
)
AUX = {name: i for i, name in enumerate(AUX_NAMES)}
N_AUX = len(AUX_NAMES)
#: the aux entries that are rates of the WORK_TERMS (W_driven, D_pair, D_contact, D_friction, D_grip)
RATE_INDEX = tuple(AUX[n] for n in ("driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate"))

# the index constants of the compiled kernels (numba freezes module-level ints into the code)
AUX_TORQUE = AUX["torque"]                                # curve torque: left element (socket) or left glued-layer reaction
AUX_DRIVE_TORQUE = AUX["drive_torque"]                    # torque the drive applies to the right grip
AUX_CONTACT_TORQUE_LEFT = AUX["contact_torque_left"]      # raw contact torque on the left grip
AUX_CONTACT_TORQUE_RIGHT = AUX["contact_torque_right"]    # raw contact torque on the right grip
AUX_U_PAIR = AUX["U_pair"]
AUX_U_CONTACT = AUX["U_contact"]
AUX_U_SPRING = AUX["U_spring"]
AUX_U_GRAVITY = AUX["U_gravity"]
AUX_KE = AUX["KE"]
AUX_DRIVEN_POWER = AUX["driven_power"]
AUX_D_PAIR = AUX["D_pair_rate"]
AUX_D_CONTACT = AUX["D_contact_rate"]
AUX_D_FRICTION = AUX["D_friction_rate"]
AUX_D_GRIP = AUX["D_grip_rate"]
