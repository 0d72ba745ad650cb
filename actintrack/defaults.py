"""The default physical parameters (the paper's, Liu et al. PNAS 2018), written once.

The fields of :class:`actintrack.flow.Physics` and :class:`actintrack.flow.Flow`
default to these, and so do the formulas of :mod:`actintrack.shear` when a
value is left out. Nothing else writes them. A module of constants only, so
that both can import it (``shear`` sits below ``flow``).
"""

#: Solvent viscosity, Pa s: 45.5 % sucrose at 20 C.
VISCOSITY_PA_S = 5.6e-3
#: Persistence length, um: phalloidin-stabilised actin.
LP_UM = 17.0
#: Temperature, degrees Celsius.
TEMPERATURE_C = 20.0
#: Filament diameter, nm (actin).
DIAMETER_NM = 8.0
#: 1-sigma uncertainty of the contour length, um.
SIGMA_LENGTH_UM = 0.5
#: 1-sigma uncertainty of lp, um.
SIGMA_LP_UM = 1.0
#: 1-sigma uncertainty of the shear rate, 1/s.
SIGMA_SHEAR_RATE_S = 0.1
#: The channel: width along the gradient, height along the optical axis, focal plane above the bottom, um.
WIDTH_UM, HEIGHT_UM, Z_UM = 150.0, 500.0, 150.0
