"""Layout of the auxiliary output vector every force kernel fills (reference and compiled).

Index names are the keys of :data:`AUX`; the order is the kernels' contract.
"""
AUX_NAMES = (
    "torque", "drive_torque", "contact_torque_left", "contact_torque_right",
    "U_pair", "U_contact", "U_spring", "U_gravity", "KE",
    "driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate",
)
AUX = {name: i for i, name in enumerate(AUX_NAMES)}
#: the aux entries that are rates of the WORK_TERMS (W_driven, D_pair, D_contact, D_friction, D_grip)
RATE_INDEX = tuple(AUX[n] for n in ("driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate"))
