"""The thesis's first system (ch. 3) on the synthetic DALK plant of :mod:`jmpc.benchmarks.needle`:
needle models, the needle-advancement QP MPC and its evaluation."""
from jmpc.needle.models import all_models, arx4_da_rn, arx4_na, arx4_nd_ra, arx4_ndas, arx_nda, mlp_autompc, rigid

__all__ = ["arx4_da_rn", "arx4_na", "arx4_nd_ra", "arx4_ndas", "arx_nda", "all_models", "mlp_autompc", "rigid"]
