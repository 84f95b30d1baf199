# The paper's microrobot (Larbi et al. 2023, Table 1), SI units.
# Only measured quantities live here. Volume, density, the drag and gain coefficients
# a = 6 pi eta r / m and b = M / rho, and the gradient limit u_max = F_max / (V M) are derived
# by microrobot_control.config.Robot. Table 1 prints the density as 8 kg/m^3: m / V gives
# 7500 kg/m^3, so the density is not an input at all.
viscosity: 16.0e-3      # eta [Pa s], blood
radius: 2.5e-4          # r [m]
mass: 4.9087e-7         # m [kg]
magnetization: 1.95e6   # M [A/m]
max_force: 1.0e-5       # F_max [N], the input bound of Sec. 4.1 (coil heating)
