"""Configuration of the autopilot process, built once at the edge (autopilot.__main__)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from autopilot.control.ground_contact import GroundContactConfig
from autopilot.estimation.navigation import NavConfig
from marscoax_base.wire import GCS_PORT, api_port, autopilot_hil_port, ground_port, hil_port, sysid_of

STATE_SOURCES = ("truth", "estimate")


@dataclass(frozen=True, slots=True)
class StateSourceConfig:
    """Where the controller's state comes from (design §10): ``kind`` 'estimate' = the EKF on the
    simulated IMU, laser and visual odometry (autopilot.estimation.navigation); 'truth' = the
    sim's truth (the paper's full-state assumption), optionally with seeded white noise and a
    latency in control steps; None = the default (see ``resolved``)."""

    kind: str | None = None

    pos_noise_m: float = 0.0
    vel_noise_mps: float = 0.0
    att_noise_rad: float = 0.0
    rate_noise_radps: float = 0.0
    latency_steps: int = 0
    seed: int = 0

    def resolved(self, paper: str | None) -> str:
        """The source flown. Default: the estimate for missions, as a flight stack flies on its own
        navigation; the truth for the paper's references (``paper`` set: --paper h3|h5, reproduce),
        so the paper's tables stay comparable (design §10, README "Navigation")."""
        if self.kind is not None:
            if self.kind not in STATE_SOURCES:
                raise ValueError(f"state source must be one of {STATE_SOURCES}, got {self.kind!r}")
            return self.kind
        return "truth" if paper is not None else "estimate"


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    instance: int = 0
    preset: str = "mission"              # the paper's experiments (--paper) pass "paper"
    paper: str | None = None             # 'h3' | 'h5': fly the paper's reference, armed from t = 0
    ground_bind: tuple[str, int] | None = None
    gcs_targets: tuple[tuple[str, int], ...] | None = None
    sim_host: str = "127.0.0.1"
    sim_port: int | None = None          # default 4560 + instance
    hil_bind: tuple[str, int] | None = None  # our HIL socket; default 127.0.0.1:4660+N, the sim's --autopilot
    hil_timeout_s: float = 1.0           # start value of FS_HIL_TIMEOUT (wall s without HIL data -> failsafe)
    state_source: StateSourceConfig = field(default_factory=StateSourceConfig)
    nav: NavConfig = field(default_factory=NavConfig)
    # take-off: the controller starts over while the legs may hold the vehicle (missions only)
    ground_contact: GroundContactConfig = field(default_factory=GroundContactConfig)
    nav_monitor: bool = False            # run the estimator beside a truth-fed flight (est_* figures)
    zenoh: bool = True
    zenoh_args: object = None            # argparse namespace for autopilot.io.zenoh_config
    summary_path: Path | None = None     # write the flight summary JSON here on exit
    exit_when_done: bool = False         # paper mode: exit after the reference ends
    paper_duration_s: float | None = None  # paper mode: end the reference here (None: its own 50 s)
    signing_key: Path | None = None
    allow_unsigned: tuple[tuple[str, int], ...] = ()  # ground peers trusted without signatures
    log_pacing: bool = True              # lockstep: wait for the logger's acks (autopilot.io.log_pacer)
    wait_logger_s: float = 0.0           # before flying, wait this long for a logger to link (wall s)
    # the controller step's compiled twin, loaded from the disk cache before the loop (docs/design.md
    # §4.1; the same numbers to the bit)
    jit: bool = True
    # lockstep: compile the twin beside the flight when the cache lacks it (else: load it or stay Python)
    jit_build: bool = False

    @property
    def sysid(self) -> int:
        return sysid_of(self.instance)

    @property
    def sim_addr(self) -> tuple[str, int]:
        return (self.sim_host, self.sim_port if self.sim_port is not None else hil_port(self.instance))

    @property
    def hil_bind_addr(self) -> tuple[str, int]:
        return self.hil_bind or ("127.0.0.1", autopilot_hil_port(self.instance))

    @property
    def ground_addr(self) -> tuple[str, int]:
        return self.ground_bind or ("127.0.0.1", ground_port(self.instance))

    @property
    def targets(self) -> tuple[tuple[str, int], ...]:
        if self.gcs_targets is not None:
            return self.gcs_targets
        # once each: instance 10's API port is the GCS port (marscoax_base.wire.shared_api_port_warning)
        return tuple(dict.fromkeys((("127.0.0.1", GCS_PORT), ("127.0.0.1", api_port(self.instance)))))
