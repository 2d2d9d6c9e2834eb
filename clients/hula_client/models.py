"""What the service answers, as frozen pydantic models (read with ``model_validate``).

Unknown fields are ignored, so a newer service with more fields still reads; the client's
core turns a :class:`pydantic.ValidationError` into :class:`~hula_client.errors.DecodeError`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Decision = Literal["act", "ask"]
StepDecision = Literal["act", "ask", "expert"]
"""A step's: ``expert`` where an expert call of a continuous policy holds control (the steps
after the one that asked, ``call_steps - 1`` of them), spending nothing."""
Action = int | tuple[float, ...]
"""A discrete policy's move, or a continuous policy's command (its numbers, flattened)."""


class Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="ignore")


class ObservationSpec(Model):
    kind: str
    """``position`` (``[row, col]``) or ``window`` (a grid around the robot), or an
    environment's Gymnasium space: ``Box``, ``Discrete``, ``MultiDiscrete`` or ``Dict``."""
    shape: tuple[int, ...]
    dtype: str
    low: float | str | list[float | str] | None = None
    """One number when uniform, else one per entry (``"inf"``/``"-inf"``); none for ``Dict``."""
    high: float | str | list[float | str] | None = None
    space: dict[str, Any] | None = None
    """An environment's whole space as data."""


class ActionSpace(Model):
    """What a policy answers: moves (``Discrete``), or commands of a ``Box``."""

    kind: str
    """``Discrete`` or ``Box``."""
    n: int | None = None
    """Discrete: how many moves."""
    names: tuple[str, ...] | None = None
    """Discrete: the moves' names."""
    shape: tuple[int, ...] | None = None
    """Box: a command's shape (commands travel flattened)."""
    low: tuple[float, ...] | None = None
    """Box: lower bounds, flattened."""
    high: tuple[float, ...] | None = None
    """Box: upper bounds, flattened."""
    safe: tuple[float, ...] | None = None
    """Box: the command to hold while waiting for an expert."""

    @property
    def continuous(self) -> bool:
        return self.kind == "Box"


class PolicySummary(Model):
    name: str
    kind: str
    algorithm: str
    """``hula`` (asks by variance) or ``penalty`` (decides its own calls)."""
    world: str
    observation: ObservationSpec
    actions: tuple[str, ...]
    """The moves' names (none for continuous actions)."""
    action_space: ActionSpace | None = None
    """``None`` from a service older than continuous actions (moves, then)."""
    digest: str


class WorldInfo(Model):
    name: str
    rows: int
    cols: int
    slip: float
    observation: str
    horizon: int
    map: str = Field(repr=False)


class CalibrationPoint(Model):
    """Expected calls, return and success per episode when asking at variance >= threshold."""

    threshold: float | None
    """``None``: never ask."""
    mean_calls: float
    mean_return: float
    success_rate: float


class PolicyDetail(PolicySummary):
    world_info: WorldInfo | None = None
    """A grid world's policy: its world (``None`` for an environment's)."""
    env: dict[str, Any] | None = None
    """An environment's policy: its env spec (id, kwargs, wrappers, actions, slip)."""
    training: dict[str, Any] = Field(default_factory=dict, repr=False)
    settings: dict[str, Any] = Field(default_factory=dict, repr=False)
    call_steps: int = 1
    """Steps one expert call lasts (above 1 for continuous actions): the asking step and the
    ``call_steps - 1`` after it are the expert's, for one call of the budget."""
    calibration: tuple[CalibrationPoint, ...] = Field(default=(), repr=False)


class PolicyList(Model):
    policies: tuple[PolicySummary, ...]


class DecisionResult(Model):
    """A stateless decision: ``ask`` means call the expert instead of taking ``action``."""

    decision: Decision
    action: Action
    """The move, or for continuous actions the command (a tuple of numbers)."""
    action_name: str
    variance: float
    q_values: tuple[float, ...]
    """Q of each move; for continuous actions one number, Q at the command."""
    disagreement: float | None = None
    """Continuous actions: ``|Q1 - Q2|``, the twin critics' disagreement."""

    @property
    def ask(self) -> bool:
        return self.decision == "ask"

    @property
    def move(self) -> int:
        """:attr:`action` of a discrete policy, typed as the move it is (``TypeError`` for a
        continuous policy's command)."""
        if not isinstance(self.action, int):
            raise TypeError("this policy answers commands (continuous actions): read .command")
        return self.action

    @property
    def command(self) -> tuple[float, ...]:
        """:attr:`action` of a continuous policy, typed as the command it is (``TypeError`` for
        a discrete policy's move)."""
        if isinstance(self.action, int):
            raise TypeError("this policy answers moves (discrete actions): read .move")
        return self.action


class Decisions(Model):
    policy: str
    threshold: float | None
    decisions: tuple[DecisionResult, ...]


class StepResult(DecisionResult):
    """One step of a session: ``act`` (take ``action``) or ``ask`` (call the expert); for
    continuous actions also ``expert`` (a step of the call an earlier step asked for)."""

    decision: StepDecision  # type: ignore[assignment]  # a step's has one more value
    session_id: str
    index: int
    budget_left: int
    budget_exhausted: bool
    """The policy wanted to ask but no budget was left."""
    replayed: bool
    """A retry of a step already decided: the stored answer, nothing spent."""
    help_request: str | None = None
    """The help request an ask opened (sessions whose expert is the service's)."""
    expert_in_control: bool = False
    """Continuous actions: the expert commands this step (``ask`` or ``expert``)."""
    call_index: int | None = None
    """Continuous actions: the step that asked for the call in control."""
    call_steps_left: int = 0
    """Continuous actions: the call's steps still to come after this one."""
    hold_action: tuple[float, ...] | None = None
    """Continuous actions, ``ask``: the command to hold while the expert is asked."""

    @property
    def expert(self) -> bool:
        """A step of an expert call that an earlier step asked for: the expert commands it."""
        return self.decision == "expert"


class Outcome(Model):
    episode_return: float
    success: bool
    steps: int


class SessionInfo(Model):
    id: str
    policy: str
    status: str
    """``active``, ``ended`` or ``expired``."""
    budget: int
    budget_left: int
    threshold: float | None
    target_calls: float | None
    expected_calls: float | None
    steps: int
    asks: int
    expert_reports: int
    created_at: datetime = Field(repr=False)
    updated_at: datetime = Field(repr=False)
    expires_at: datetime | None = Field(repr=False)
    outcome: Outcome | None
    expert: str = "robot"
    """``robot`` (the robot calls its own expert) or ``service`` (help requests)."""
    expert_timeout_s: float | None = None
    refunds: int = 0
    """Calls given back: help requests that no expert answered in time."""


class ExpertAnswer(Model):
    """What became of a step's help request (sessions whose expert is the service's)."""

    session_id: str
    index: int
    state: str
    """``open`` or ``claimed`` (still waiting), ``answered``, or ``expired`` (no answer in
    time: the call was refunded, act on your own)."""
    action: Action | None
    """The expert's move (or command), once answered."""
    action_name: str | None = None
    answered_by: str | None = None
    deadline: datetime | None = Field(None, repr=False)
    budget_left: int | None = None
    """Expired: the session's budget left, the refunded call included."""

    @property
    def pending(self) -> bool:
        """Still waiting for an expert: wait again."""
        return self.state in ("open", "claimed")


class HelpImage(Model):
    """The image of the scene a robot attached to a help request (the person sees it)."""

    content_type: str
    """``image/png`` or ``image/jpeg``."""
    width: int
    height: int
    size: int
    """Its bytes."""
    uploaded_at: datetime = Field(repr=False)
    request_id: str | None = None
    """The help request's id (in the answer to an attach)."""


class HelpRequest(Model):
    """A step that asked, waiting for (or given) a human expert's answer."""

    id: str
    session_id: str
    index: int
    policy: str
    observation: Any
    suggested_action: Action
    """The policy's own move (or command)."""
    suggested_action_name: str
    q_values: tuple[float, ...]
    variance: float
    budget_left: int
    state: str
    """``open``, ``claimed``, ``answered``, ``expired`` or ``cancelled``."""
    created_at: datetime = Field(repr=False)
    deadline: datetime = Field(repr=False)
    claimed_by: str | None
    lease_expires_at: datetime | None = Field(repr=False)
    answer: Action | None
    answer_name: str | None = Field(repr=False)
    answered_by: str | None
    answered_at: datetime | None = Field(repr=False)
    image: HelpImage | None = None
    """The image of the scene the robot attached, if it did (``get_help_request_image``)."""


class HelpRequestList(Model):
    requests: tuple[HelpRequest, ...]


class ExpertRecord(Model):
    session_id: str
    index: int
    action: Action
    action_name: str
    recorded_at: datetime = Field(repr=False)
    replayed: bool


class Readiness(Model):
    status: str
    """``ready`` or ``not_ready``."""
    policies: int
    database: bool
    detail: str | None = None
    """Why not ready, where the service says."""

    @property
    def ready(self) -> bool:
        return self.status == "ready"
