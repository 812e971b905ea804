"""The thesis's first system (ch. 3) on the synthetic DALK plant of :mod:`jmpc.benchmarks.needle`:
needle models, the needle-advancement QP MPC and its evaluation."""
from jmpc.needle.models import arx4_da_rn, arx4_na, arx4_nd_ra, arx_nda, all_models, rigid

__all__ = ["arx4_da_rn", "arx4_na", "arx4_nd_ra", "arx_nda", "all_models", "rigid"]
