"""The layout of the compiled kernel's constant vector `par` (after the 90 dimensional
coefficients): shared by the kernel's Python side (`plant.kernel`, which fills it) and its numba
side (`plant._kernel_numba`, which reads it), so that neither imports the other for it."""

P_M, P_XG, P_YG, P_ZG = 0, 1, 2, 3
P_IX, P_IY, P_IZ, P_IXY, P_IYZ, P_IXZ = 4, 5, 6, 7, 8, 9
P_WB, P_MX, P_MY, P_MZ = 10, 11, 12, 13
P_PROP = 14  # 0: Gertler–Hagen (a, b, c, speed_per_rps); 1: NPS AUV II (cd, k, ct, denom)
P_PROP_ARGS = 15  # four propulsion constants
N_PAR = 19
N_DIM = 90  # the dimensional coefficients, in finhil.plant.dynamics._ORDER
