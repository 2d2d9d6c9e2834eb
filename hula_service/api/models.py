"""Request and response bodies of the API (requests strict: no silent type coercion, but a
whole-number float is the integer it equals, as in JSON Schema)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, TypeVar, Union

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    StrictFloat,
    Tag,
    WithJsonSchema,
    model_validator,
)

from hula_service.api.experts.image_models import HelpImageInfo
from hula_service.policies.actionbox import MAX_ACTION_SIZE
from hula_service.policies.policy import MAX_WINDOW

Number = Annotated[StrictFloat, Field(allow_inf_nan=False)]
"""A finite JSON number (integers are accepted; strings and booleans are not)."""
MAX_INT = 2**31 - 1
MAX_MOVES = 1024
"""The most actions a served policy's expert may choose from."""
"""The largest whole number a request may hold (budgets, indexes, steps)."""


M = TypeVar("M", bound=BaseModel)


def model_of(model: type[M], source: object, **given: Any) -> M:
    """``model`` of ``source`` (a store's row, a world): each field the attribute of its name,
    but for those ``given``."""
    same = {name: getattr(source, name) for name in model.model_fields if name not in given}
    return model.model_validate({**same, **given})


def _whole(value: Any) -> Any:
    """A float with no fraction as the integer it is: JSON Schema counts ``3.0`` an integer."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def whole_number(ge: int, le: int) -> Any:
    """An integer field of a request, ``ge`` to ``le``: ``3`` or ``3.0``; not ``3.5``, ``"3"``
    or ``true``."""
    return Annotated[int, Field(ge=ge, le=le), BeforeValidator(_whole)]


MAX_SIDE = MAX_WINDOW
"""The longest list in an observation: a window's side (a position has 2 numbers)."""
MAX_OBSERVATION_DIMS = 3
"""The most dimensions of one observation (an image's height, width and channels)."""
MAX_BATCH_LIMIT = 65_536
"""The most observations in one decide request whatever ``HULA_MAX_BATCH`` says."""
FIELD_SLACK = 16
"""Unknown fields a body may carry and still be parsed, each answered as an error."""


def _depth(value: Any) -> int:
    """How deep the numbers of nested lists sit, judged by the first items (0: not a list)."""
    depth = 0
    while isinstance(value, list):
        depth += 1
        if not value:
            break
        value = value[0]
    return depth


def _nested(depths: tuple[int, ...], *, batch: bool = False) -> Any:
    """Nested lists of finite numbers, numbers ``depths`` lists deep (checked in pydantic-core).

    The tags ('1-d', ...) pick the one type the input can be, so errors are about that type;
    problem answers leave them out of ``loc``. Every list is capped (``MAX_SIDE`` items, the
    outermost of a ``batch`` ``MAX_BATCH_LIMIT``) and stops at its first bad item, so a long
    list of bad items costs one error, not one each.
    """
    members: list[Any] = []
    schemas: list[dict[str, Any]] = []
    for d in depths:
        t: Any = Number
        schema: dict[str, Any] = {"type": "number"}
        for level in range(d):
            cap = MAX_BATCH_LIMIT if batch and level == d - 1 else MAX_SIDE
            t = Annotated[list[t], Field(max_length=cap, fail_fast=True)]
            schema = {"type": "array", "items": schema, "maxItems": cap}
        members.append(Annotated[t, Tag(f"{d}-d")])
        schemas.append(schema)
    want = (
        " or ".join(f"{d}" for d in depths) if len(depths) < 3 else f"{depths[0]} to {depths[-1]}"
    )
    union: Any = Union[tuple(members)]  # noqa: UP007  (built from a tuple of types)

    def tag(value: Any) -> str | None:
        if value == []:  # an empty list fits the shallowest type
            return f"{depths[0]}-d"
        depth = _depth(value)
        return f"{depth}-d" if depth in depths else None

    discriminator = Discriminator(
        tag,
        custom_error_type="nesting",
        custom_error_message=f"must be lists of numbers nested {want} deep",
    )
    return Annotated[union, discriminator, WithJsonSchema({"anyOf": schemas})]


if TYPE_CHECKING:  # built at run time; to mypy, lists
    Observation = list[Any]
    ObservationBatch = list[Any]
else:
    Observation = _nested(tuple(range(MAX_OBSERVATION_DIMS + 1)))
    """One observation: ``[row, col]`` for position worlds, a ``window`` x ``window`` grid, or
    an environment's (a number for Discrete, up to 3-d arrays for Box and MultiDiscrete)."""
    ObservationBatch = _nested(tuple(range(1, MAX_OBSERVATION_DIMS + 2)), batch=True)
    """A list of observations."""
Threshold = Annotated[StrictFloat, Field(allow_inf_nan=False)]
PolicyName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
SessionId = Annotated[str, Field(pattern=r"^[0-9a-f]{32}$")]
if TYPE_CHECKING:
    StepIndex = int
    Move = int
    Budget = int
else:
    StepIndex = whole_number(0, MAX_INT)
    Move = whole_number(0, MAX_MOVES - 1)  # each policy checks its own (Registry.check_move)
    Budget = whole_number(0, 1_000_000_000)
Decision = Literal["act", "ask"]
StepDecision = Literal["act", "ask", "expert"]
"""A step's: ``expert`` where an expert call of a continuous policy holds control."""
if TYPE_CHECKING:
    Command = list[float]
    ActionIn = int | list[float]
else:
    Command = Annotated[list[Number], Field(min_length=1, max_length=MAX_ACTION_SIZE)]
    """A continuous command: its numbers, flattened (each policy checks its shape and bounds:
    :meth:`~hula_service.api.registry.Registry.check_action`)."""
    ActionIn = Annotated[
        Union[Annotated[Move, Tag("as-move")], Annotated[Command, Tag("as-command")]],  # noqa: UP007
        Discriminator(
            lambda v: "as-command" if isinstance(v, list) else "as-move",
            custom_error_type="action",
            custom_error_message="must be a move (a whole number) or a command (a list of numbers)",
        ),
    ]
    """What an expert did: a move of a discrete policy, or a continuous policy's command (the
    tags stay out of a problem's ``loc``, as :func:`_nested`'s do)."""
ActionOut = int | list[float]
"""A discrete policy's move, or a continuous policy's command (flattened, within its bounds)."""
ExpertMode = Literal["robot", "service"]
HelpState = Literal["open", "claimed", "answered", "expired", "cancelled"]
DEFAULT_EXPERT_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class BodyLimits:
    """What one request body may hold, checked on its bytes before it is parsed."""

    observation_numbers: int
    """The most numbers in one observation (of the policy asked, or of any served one)."""
    max_batch: int
    """The most observations in one decide request."""
    served: str = "the served policies"
    """Whose observations, for messages: ``"the 'trap' policy"``."""


STATIC_LIMITS = BodyLimits(observation_numbers=MAX_SIDE * MAX_SIDE, max_batch=MAX_BATCH_LIMIT)
"""The limits of the request models themselves, with no policy or setting known."""


class RequestBody(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")
    batched: ClassVar[bool] = False
    """Whether the body may hold a batch of observations."""

    @classmethod
    def max_members(cls) -> int:
        """The most ``name: value`` members a body may have (its fields, and a few more).

        A bound on the body's colons, as none of its strings holds one: a model with strings
        that may (free text, times) raises this and :meth:`max_values` by their length.
        """
        return len(cls.model_fields) + FIELD_SLACK

    @classmethod
    def max_values(cls, limits: BodyLimits) -> int:
        """The most array items and members, together, that a body may have under ``limits``.

        A bound on the body's commas: a valid body has fewer, whatever its whitespace.
        """
        return cls.max_members()


# --- policies ----------------------------------------------------------------------------------


Bound = float | str | list[float | str]
"""A space's bound: one number when uniform, else one per entry (``"inf"``/``"-inf"``)."""


class ObservationSpec(BaseModel):
    kind: Literal["position", "window", "Box", "Discrete", "MultiDiscrete", "Dict"] = Field(
        description="A grid world's position or window, or an environment's Gymnasium space"
    )
    shape: list[int] = Field(description="One observation's shape ([] for Discrete and Dict)")
    dtype: str
    low: Bound | None = None
    high: Bound | None = None
    space: dict[str, Any] | None = Field(
        None, description="An environment's whole space as data (Dict: its members)"
    )


class WorldInfo(BaseModel):
    name: str
    rows: int
    cols: int
    slip: float
    observation: Literal["position", "window"]
    horizon: int = Field(description="Steps per episode used by the calibration")
    map: str = Field(description="The map as text: . free, # obstacle, T trap, G goal, S start")


class CalibrationPoint(BaseModel):
    """Exact expected outcome per episode when asking at variance >= threshold (no budget)."""

    threshold: float | None = Field(description="null: never ask")
    mean_calls: float
    mean_return: float
    success_rate: float


class ActionSpace(BaseModel):
    """What a policy answers: moves (``Discrete``), or commands of a ``Box`` space."""

    kind: Literal["Discrete", "Box"]
    n: int | None = Field(None, description="Discrete: how many moves (0 to n - 1)")
    names: list[str] | None = Field(None, description="Discrete: the moves' names")
    shape: list[int] | None = Field(
        None, description="Box: a command's shape (commands travel flattened)"
    )
    low: list[float] | None = Field(None, description="Box: lower bounds, flattened")
    high: list[float] | None = Field(None, description="Box: upper bounds, flattened")
    safe: list[float] | None = Field(
        None, description="Box: the command a robot holds while it waits for an expert"
    )


class PolicySummary(BaseModel):
    name: str
    kind: str
    algorithm: Literal["hula", "penalty"]
    world: str
    observation: ObservationSpec
    actions: list[str] = Field(description="The moves' names (none for continuous actions)")
    action_space: ActionSpace
    digest: str = Field(description="SHA-256 of the artifact's files")


class PolicyList(BaseModel):
    policies: list[PolicySummary]


class PolicyDetail(PolicySummary):
    world_info: WorldInfo | None = Field(description="A grid world's policy: its world")
    env: dict[str, Any] | None = Field(
        None, description="An environment's policy: its env spec (id, kwargs, wrappers, slip)"
    )
    training: dict[str, Any]
    settings: dict[str, Any]
    call_steps: int = Field(
        1,
        description="Steps one expert call lasts: the asking step and the call_steps - 1 after "
        "it are the expert's, for one call of the budget (above 1 for continuous actions)",
    )
    calibration: list[CalibrationPoint] = Field(
        description="Expected expert calls per episode by variance threshold, thresholds "
        "ascending, the last null (never ask); empty for penalty policies, which decide their "
        "own calls"
    )


class DecideRequest(RequestBody):
    """Give ``observation`` (one) or ``observations`` (a batch)."""

    model_config = ConfigDict(  # the rule of _one_of, for the schema: one of the two not null
        json_schema_extra={
            "oneOf": [
                {"required": [field], "properties": {field: {"not": {"type": "null"}}}}
                for field in ("observation", "observations")
            ]
        }
    )

    observation: Observation | None = None
    observations: ObservationBatch | None = Field(
        None, description="At most HULA_MAX_BATCH observations (1024 unless set)"
    )
    threshold: Threshold | None = Field(
        None, description="Ask where the variance is at or above it (HULA policies only)"
    )

    @model_validator(mode="after")
    def _one_of(self) -> DecideRequest:
        if (self.observation is None) == (self.observations is None):
            raise ValueError("give exactly one of 'observation' and 'observations'")
        return self

    batched: ClassVar[bool] = True

    @classmethod
    def max_values(cls, limits: BodyLimits) -> int:
        batch = limits.max_batch * (limits.observation_numbers + 1)
        return cls.max_members() + max(limits.observation_numbers, batch)


class DecisionOut(BaseModel):
    decision: Decision = Field(description="ask: call the expert instead of acting")
    action: ActionOut = Field(
        description="The policy's own move (0 up, 1 down, 2 left, 3 right in the grid worlds), "
        "or, for continuous actions, its command: a list of numbers within the bounds"
    )
    action_name: str = Field(description="The move's name (a command: its numbers as text)")
    variance: float
    q_values: list[float] = Field(
        description="Q of each move; for continuous actions one number, Q at the command"
    )
    disagreement: float | None = Field(
        None, description="Continuous actions only: |Q1 - Q2|, the twin critics' disagreement"
    )


class DecideResponse(BaseModel):
    policy: str
    threshold: float | None
    decisions: list[DecisionOut]


# --- sessions ----------------------------------------------------------------------------------


class SessionCreate(RequestBody):
    """A HULA policy needs ``threshold`` or ``target_calls``; a penalty policy takes neither."""

    model_config = ConfigDict(
        json_schema_extra={
            "allOf": [
                {  # not both
                    "not": {
                        "required": ["threshold", "target_calls"],
                        "properties": {
                            "threshold": {"type": "number"},
                            "target_calls": {"type": "number"},
                        },
                    }
                },
                {  # a timeout only for the service's expert
                    "if": {"required": ["expert"], "properties": {"expert": {"const": "service"}}},
                    "else": {"not": {"required": ["expert_timeout_s"]}},
                },
            ]
        }
    )

    policy: PolicyName
    budget: Budget = Field(description="Expert calls allowed in this session")
    threshold: Threshold | None = None
    target_calls: Annotated[float, Field(ge=0, le=MAX_INT, allow_inf_nan=False)] | None = Field(
        None, description="Expected calls per episode; the service picks the threshold"
    )
    expert: ExpertMode = Field(
        "robot",
        description="robot: the robot calls its own expert and reports the action; service: "
        "each ask opens a help request that experts answer through the service",
    )
    expert_timeout_s: Annotated[StrictFloat, Field(ge=1, le=86_400, allow_inf_nan=False)] = Field(
        DEFAULT_EXPERT_TIMEOUT_S,
        description="With expert 'service': how long a help request waits for an answer "
        "before it expires (the call is then refunded)",
    )

    @model_validator(mode="after")
    def _not_both(self) -> SessionCreate:
        if self.threshold is not None and self.target_calls is not None:
            raise ValueError("give 'threshold' or 'target_calls', not both")
        if self.expert != "service" and "expert_timeout_s" in self.model_fields_set:
            raise ValueError("'expert_timeout_s' is only for sessions whose expert is 'service'")
        return self


class Outcome(BaseModel):
    episode_return: float
    success: bool
    steps: int


class SessionEnd(RequestBody):
    episode_return: Annotated[StrictFloat, Field(allow_inf_nan=False)]
    success: bool
    steps: StepIndex = Field(description="Steps in the episode")


class SessionOut(BaseModel):
    id: str
    policy: str
    status: Literal["active", "ended", "expired"]
    budget: int
    budget_left: int
    threshold: float | None = Field(description="null: never ask (HULA) or not used (penalty)")
    target_calls: float | None
    expected_calls: float | None = Field(description="Calibrated calls per episode, if known")
    steps: int
    asks: int
    expert_reports: int
    created_at: datetime
    updated_at: datetime
    expires_at: datetime | None = Field(description="When an active session expires if idle")
    outcome: Outcome | None
    expert: ExpertMode
    expert_timeout_s: float | None = Field(description="With expert 'service'")
    refunds: int = Field(description="Calls given back: help requests no expert answered in time")


class StepRequest(RequestBody):
    index: StepIndex = Field(description="The step's number in the episode; a retry reuses it")
    observation: Observation

    @classmethod
    def max_values(cls, limits: BodyLimits) -> int:
        return cls.max_members() + limits.observation_numbers


class StepResponse(BaseModel):
    session_id: str
    index: int
    decision: StepDecision = Field(
        description="ask: call the expert, then report its action; expert (continuous actions "
        "only): a step of an expert call that an earlier step asked for, nothing spent"
    )
    action: ActionOut = Field(
        description="The policy's own move, or command for continuous actions (what to do "
        "when decision is act)"
    )
    action_name: str
    variance: float
    q_values: list[float]
    disagreement: float | None = Field(None, description="Continuous actions only: |Q1 - Q2|")
    expert_in_control: bool | None = Field(
        None,
        description="Continuous actions only: the expert commands this step (ask or expert)",
    )
    call_index: int | None = Field(
        None,
        description="Continuous actions only: the step that asked for the call in control "
        "(report to it, or wait for its help request's answer)",
    )
    call_steps_left: int | None = Field(
        None,
        description="Continuous actions only: steps of the call still to come after this one",
    )
    hold_action: list[float] | None = Field(
        None,
        description="Continuous actions, decision ask: the policy's safe command, which the "
        "robot holds while it waits for the expert",
    )
    budget_left: int
    budget_exhausted: bool = Field(description="The policy wanted to ask but no budget was left")
    replayed: bool = Field(description="A retry: the stored decision, nothing spent")
    help_request: str | None = Field(
        None,
        description="With expert 'service', an ask opens this help request: wait for its answer "
        "with GET .../steps/{index}/expert?wait=S",
    )


class ExpertReport(RequestBody):
    action: ActionIn = Field(
        description="The expert's move, or for continuous actions the command it applied "
        "(flattened, within the bounds)"
    )

    @classmethod
    def max_values(cls, limits: BodyLimits) -> int:
        return cls.max_members() + MAX_ACTION_SIZE


class ExpertRecord(BaseModel):
    session_id: str
    index: int
    action: ActionOut
    action_name: str
    recorded_at: datetime
    replayed: bool


# --- help requests -----------------------------------------------------------------------------


class HelpRequestOut(BaseModel):
    """A step that asked, waiting for (or given) a human expert's answer."""

    id: str
    session_id: str
    index: int
    policy: str
    observation: Any = Field(description="The observation the robot sent")
    suggested_action: ActionOut = Field(description="The policy's own move or command")
    suggested_action_name: str
    q_values: list[float]
    variance: float
    budget_left: int = Field(description="The session's budget left after this call")
    state: HelpState
    created_at: datetime
    deadline: datetime = Field(description="Expires unanswered at this time")
    claimed_by: str | None
    lease_expires_at: datetime | None
    answer: ActionOut | None = Field(description="The expert's move or command")
    answer_name: str | None
    answered_by: str | None
    answered_at: datetime | None
    image: HelpImageInfo | None = Field(
        None,
        description="The image of the scene the robot attached (GET /v1/help-requests/{id}/image "
        "gives it), or none",
    )


class HelpRequestList(BaseModel):
    requests: list[HelpRequestOut]


class HelpClaim(RequestBody):
    lease_s: Annotated[StrictFloat, Field(ge=1, le=3600, allow_inf_nan=False)] = Field(
        30, description="How long the claim holds unless renewed or answered"
    )


class HelpAnswer(RequestBody):
    action: ActionIn = Field(
        description="A move, or for continuous actions one command (flattened, within the "
        "bounds), which the robot holds for the whole call"
    )

    @classmethod
    def max_values(cls, limits: BodyLimits) -> int:
        return cls.max_members() + MAX_ACTION_SIZE


class ExpertWait(BaseModel):
    """What became of a step's help request."""

    session_id: str
    index: int
    state: HelpState
    action: ActionOut | None = Field(description="The expert's move or command, once answered")
    action_name: str | None
    answered_by: str | None
    deadline: datetime


# --- operations --------------------------------------------------------------------------------


class Health(BaseModel):
    status: Literal["ok"]


class Readiness(BaseModel):
    status: Literal["ready", "not_ready"]
    policies: int
    database: bool
