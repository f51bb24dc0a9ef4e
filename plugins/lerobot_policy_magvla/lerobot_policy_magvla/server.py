"""``magvla-policy-server``: LeRobot's async-inference policy server with Mag-VLA among its policies.

    GPU box: magvla-policy-server --host=0.0.0.0 --port=8080 --fps=10
    rig PC:  python -m lerobot.async_inference.robot_client --robot.type=magvla_rig --policy_type=magvla
             --pretrained_name_or_path=RUN/policy --server_address=GPU_BOX:8080 ...   (docs/lerobot.md)

LeRobot's own ``python -m lerobot.async_inference.policy_server`` serves only its listed policies and imports no
plugin; this is that server (its config, its gRPC service, its protocol) with the changes
``magvla_data.dataset.lerobot_compat.magvla_policy_server`` lists. The client is LeRobot's, unchanged. LeRobot's
protocol pickles observations and actions: serve only on loopback or a lab network you trust.
"""

from dataclasses import dataclass, field

import draccus
from lerobot.async_inference.configs import PolicyServerConfig

from magvla_data.contract import RECORD_QUALITY
from magvla_data.errors import ConfigError


@dataclass
class MagvlaPolicyServerConfig(PolicyServerConfig):
    """LeRobot's ``PolicyServerConfig`` (``--host``, ``--port``, ``--fps``, ``--inference_latency``,
    ``--obs_queue_timeout``) and:

    Args:
        jpeg_quality: JPEG quality each live frame goes through before Mag-VLA sees it, as its training frames did
            (the recorders' 85; 0: frames as the client sends them).
    """

    jpeg_quality: int = field(default=RECORD_QUALITY, metadata={"help": "JPEG quality of the frames the policy sees"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg_quality must be in 0..100 (0: frames as sent), got {self.jpeg_quality}")


@draccus.wrap()
def serve(cfg: MagvlaPolicyServerConfig) -> None:
    import lerobot_policy_magvla  # noqa: F401  (registers --policy_type=magvla)
    from magvla_data.dataset.lerobot_compat import serve_policy

    serve_policy(cfg)


def main() -> None:
    """The console script: bad options are one line and exit 2; Ctrl-C stops the server."""
    import logging
    import sys

    logging.basicConfig(level=logging.INFO)
    from draccus.utils import DecodingError, ParsingError

    try:
        serve()
    except (ConfigError, DecodingError, ParsingError) as exc:
        cause = exc.__cause__ if isinstance(exc.__cause__, ConfigError | ValueError) else exc  # draccus wraps it
        print(f"magvla-policy-server: {str(cause).strip().splitlines()[0]}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
