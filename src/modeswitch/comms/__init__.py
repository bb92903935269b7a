"""Communication model: finite-blocklength rate, bandwidth, load and a 5G NR link."""

from modeswitch.comms._validation import CommsParameterError
from modeswitch.comms.bandwidth import required_bandwidth, users_supported
from modeswitch.comms.load import communication_load, load_reduction
from modeswitch.comms.normal_approximation import (
    achievable_rate,
    channel_dispersion,
    decoding_error_probability,
    inverse_q,
    max_bits,
    received_snr,
    shannon_capacity,
)
from modeswitch.comms.nr import (
    NRLinkConfig,
    db_to_linear,
    dbm_to_watts,
    umi_street_canyon_path_loss_db,
)
from modeswitch.errors import renamed_names

__all__ = [
    "CommsParameterError",
    "NRLinkConfig",
    "achievable_rate",
    "channel_dispersion",
    "communication_load",
    "db_to_linear",
    "dbm_to_watts",
    "decoding_error_probability",
    "inverse_q",
    "load_reduction",
    "max_bits",
    "received_snr",
    "required_bandwidth",
    "shannon_capacity",
    "umi_street_canyon_path_loss_db",
    "users_supported",
]

# The name before #18 (one suffix for the settings) still works, warning that it moved.
__getattr__ = renamed_names(__name__, {"NRLinkParameters": "NRLinkConfig"})
