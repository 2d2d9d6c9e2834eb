// The HULA experts' console: sign in with an expert key, follow the help requests as they
// come (a server-sent event stream read with fetch), draw what each robot sees, answer: a move
// (the arrows), or, for a policy with continuous actions, a command (one number an input, each
// within its bounds, held by the robot for the whole call).
// A service without keys (the page's data-auth="none") needs no sign-in: the console
// connects at once, and shows the sign-in form only if the service answers 401 after all.
//
// A request whose robot attached an image of its scene shows it beside the numbers, fetched
// with the key (an <img src> cannot send one) and shown from a blob: URL.
//
// The key lives in `state.key` only: never in the URL, localStorage or a cookie. EventSource
// cannot send an Authorization header, hence fetch and a small parser of the SSE text.
"use strict";

(() => {
  const ACTIONS = ["up", "down", "left", "right"];
  const GLYPHS = ["↑", "↓", "←", "→"];
  const KEYS = { ArrowUp: 0, ArrowDown: 1, ArrowLeft: 2, ArrowRight: 3 };
  const KEY_NAMES = ["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"];
  const PENDING = new Set(["open", "claimed"]);
  const RECENT_MAX = 10;
  const BACKOFF_MIN_MS = 500;
  const BACKOFF_MAX_MS = 15000;
  const STABLE_MS = 10000; // a stream that lived this long resets the backoff
  const SILENCE_MS = 60000; // no event nor ping for this long: the stream is dead, reconnect
  const URGENT_S = 20;
  const LIST_LIMIT = 500; // the most a listing gives (GET /v1/help-requests?limit=)
  const LISTING = `/help-requests?state=pending&limit=${LIST_LIMIT}`;
  const FORGET_MS = 600000; // a finished request is kept this long, to refuse stale copies
  const EXPIRY_GRACE_MS = 2000; // how long past its deadline a request may await the server's word
  const MAP_CELLS = {
    ".": { name: "free", glyph: "" },
    "#": { name: "obstacle", glyph: "#" },
    T: { name: "trap", glyph: "T" },
    G: { name: "goal", glyph: "G" },
    S: { name: "start", glyph: "S" },
  };
  const WINDOW_CELLS = {
    0: { name: "free", glyph: "" },
    "-1": { name: "obstacle", glyph: "#" },
    "-2": { name: "trap", glyph: "T" },
    1: { name: "goal", glyph: "G" },
    "-5": { name: "outside", glyph: "" },
  };

  const apiRoot = document.body.dataset.apiRoot || "/v1";
  const KEYLESS = document.body.dataset.auth === "none"; // the service has no keys
  const $ = (id) => document.getElementById(id);
  const ui = {
    status: $("status"),
    login: $("login"),
    form: $("login-form"),
    key: $("api-key"),
    signIn: $("sign-in"),
    bar: $("session-bar"),
    connection: $("connection"),
    signOut: $("sign-out"),
    queue: $("queue"),
    heading: $("queue-heading"),
    count: $("pending-count"),
    empty: $("empty"),
    list: $("requests"),
    recentSection: $("recent-section"),
    recent: $("recent"),
  };

  const state = {
    key: null, // the expert's key; null without one (a service without keys)
    connected: false, // signed in (or, without keys, connected): following the requests
    me: null, // our key's name, learnt from a claim or an answer
    requests: new Map(), // id -> {req, seq}; finished ones stay, so a stale copy cannot revive them
    seq: 0, // bumped on every update, to tell which copy of a request is newer
    cards: new Map(), // id -> card (DOM nodes of a pending request)
    selected: null,
    busy: new Set(), // ids with a request in flight
    policies: new Map(), // name -> Promise of the policy's details (or null)
    recent: [],
    clockOffsetMs: 0,
    stream: null, // the AbortController of the current stream
    reconnectTimer: null,
    tickTimer: null,
    backoffMs: BACKOFF_MIN_MS,
    retryMs: null, // the stream's own `retry:` field, when it sends one
    lastEventId: null,
    dropped: false,
    liveSince: null, // when the current stream opened (null: not open)
    renderQueued: false,
    nextDomId: 0,
  };

  // --- small helpers -------------------------------------------------------------------

  function el(tag, attrs, children) {
    const node = document.createElement(tag);
    for (const [name, value] of Object.entries(attrs || {})) {
      if (value === null || value === undefined || value === false) continue;
      if (name === "className") node.className = value;
      else if (name === "text") node.textContent = value;
      else node.setAttribute(name, value === true ? "" : String(value));
    }
    for (const child of children || []) {
      if (child === null || child === undefined) continue;
      node.append(typeof child === "string" ? document.createTextNode(child) : child);
    }
    return node;
  }

  function announce(message) {
    // Cleared first, so that the same message said twice is announced twice.
    ui.status.textContent = "";
    window.setTimeout(() => {
      ui.status.textContent = message;
    }, 30);
  }

  function shortId(id) {
    return String(id).slice(0, 8);
  }

  function label(req) {
    return `session ${shortId(req.session_id)}, step ${req.index}`;
  }

  function now() {
    return Date.now() + state.clockOffsetMs;
  }

  function noteClock(response) {
    // The countdowns run against the server's clock when this machine's is clearly off.
    const date = Date.parse(response.headers.get("Date") || "");
    if (Number.isNaN(date)) return;
    const offset = date - Date.now();
    state.clockOffsetMs = Math.abs(offset) > 2000 ? offset : 0;
  }

  function formatLeft(ms) {
    if (ms <= 0) return "time is up";
    const s = Math.ceil(ms / 1000);
    const m = Math.floor(s / 60);
    return `${m}:${String(s % 60).padStart(2, "0")} left`;
  }

  function formatNumber(x) {
    const n = Number(x);
    if (!Number.isFinite(n)) return String(x);
    return n.toLocaleString(undefined, { maximumSignificantDigits: Math.abs(n) >= 1000 ? 6 : 3 });
  }

  function clockTime(iso) {
    const t = Date.parse(iso);
    return Number.isNaN(t) ? "" : new Date(t).toLocaleTimeString();
  }

  function problemText(result, what) {
    const detail = result.data && typeof result.data.detail === "string" ? result.data.detail : "";
    return detail || `${what} (HTTP ${result.status})`;
  }

  function authorization(headers) {
    if (state.key !== null) headers.Authorization = `Bearer ${state.key}`;
    return headers;
  }

  async function api(method, path, body) {
    const headers = authorization({ Accept: "application/json" });
    const init = { method, headers, cache: "no-store", credentials: "omit" };
    if (body !== undefined) {
      headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const response = await fetch(apiRoot + path, init);
    noteClock(response);
    let data = null;
    if ((response.headers.get("Content-Type") || "").includes("json")) {
      data = await response.json().catch(() => null);
    }
    return { ok: response.ok, status: response.status, data };
  }

  // --- the requests ----------------------------------------------------------------------

  function byWaiting(a, b) {
    const ta = Date.parse(a.created_at);
    const tb = Date.parse(b.created_at);
    if (ta !== tb) return ta - tb;
    return a.id < b.id ? -1 : a.id > b.id ? 1 : 0;
  }

  function waiting(req) {
    // The stored state may lag the clock a little: past its deadline, a request is done.
    return PENDING.has(req.state) && !(Date.parse(req.deadline) + EXPIRY_GRACE_MS < now());
  }

  function pending() {
    const list = [];
    for (const { req } of state.requests.values()) if (waiting(req)) list.push(req);
    return list.sort(byWaiting);
  }

  function holder(req) {
    // A claim whose lease ran out holds nothing, whether or not the server said so yet.
    if (req.state !== "claimed" || !req.claimed_by) return null;
    const lease = Date.parse(req.lease_expires_at || "");
    return Number.isNaN(lease) || lease > now() ? req.claimed_by : null;
  }

  function upsert(req, { quiet = false } = {}) {
    if (!req || typeof req.id !== "string") return;
    const known = state.requests.get(req.id);
    // Answered, expired and cancelled are final: an older copy must not bring one back.
    if (known && !PENDING.has(known.req.state)) return;
    state.seq += 1;
    state.requests.set(req.id, { req, seq: state.seq });
    if (PENDING.has(req.state)) {
      if (!known && !quiet) {
        announce(`New help request: ${req.policy}, ${label(req)}. ${pending().length} waiting.`);
      }
    } else {
      if (known) remember(req);
      window.setTimeout(() => state.requests.delete(req.id), FORGET_MS);
    }
    scheduleRender();
  }

  function merge(requests, { since = null } = {}) {
    // A listing is a snapshot: what changed on the stream after it was asked for wins.
    for (const req of requests || []) {
      const known = state.requests.get(req && req.id);
      if (since !== null && known && known.seq > since) continue;
      upsert(req, { quiet: true });
    }
  }

  function reconcile(listed, since) {
    // A pending request the listing lacks, not heard of since it was asked for, is gone.
    const ids = new Set((listed || []).map((r) => r.id));
    const whole = ids.size < LIST_LIMIT; // a full page may have left some out
    for (const [id, entry] of state.requests) {
      if (!whole) break;
      if (PENDING.has(entry.req.state) && entry.seq <= since && !ids.has(id)) {
        state.requests.delete(id);
      }
    }
    merge(listed, { since });
    scheduleRender();
  }

  function remember(req) {
    let text;
    if (req.state === "answered") {
      const by = req.answered_by ? ` by ${req.answered_by}` : "";
      text = `answered ${req.answer_name || ACTIONS[req.answer] || req.answer}${by}`;
    } else {
      text = req.state;
    }
    state.recent.unshift({ req, text, at: new Date().toLocaleTimeString() });
    state.recent.length = Math.min(state.recent.length, RECENT_MAX);
  }

  // --- answering, claiming ---------------------------------------------------------------

  async function send(id, verb, body, done) {
    const entry = state.requests.get(id);
    if (!entry || !PENDING.has(entry.req.state) || state.busy.has(id)) return;
    state.busy.add(id);
    scheduleRender();
    try {
      const path = `/help-requests/${encodeURIComponent(id)}/${verb}`;
      const result = await api("POST", path, body);
      if (result.ok && result.data) {
        learnName(result.data);
        upsert(result.data, { quiet: true });
        announce(done(result.data));
      } else if (result.status === 409) {
        announce(`Not done: ${problemText(result, "a conflict")}`);
      } else {
        announce(problemText(result, `The ${verb} was refused`));
      }
    } catch (err) {
      announce(`The service could not be reached: ${err.message}`);
    } finally {
      state.busy.delete(id);
      scheduleRender();
    }
  }

  function learnName(req) {
    if (req.state === "answered" && req.answered_by) state.me = req.answered_by;
    else if (req.state === "claimed" && req.claimed_by) state.me = req.claimed_by;
  }

  function commandText(values) {
    return `[${values.map(formatNumber).join(", ")}]`;
  }

  function answer(id, action) {
    const what = Array.isArray(action) ? commandText(action) : ACTIONS[action];
    send(id, "answer", { action }, (req) => `Answered ${what} for ${label(req)}.`);
  }

  function claim(id) {
    send(id, "claim", {}, (req) => `You hold ${label(req)}; answer before the claim runs out.`);
  }

  function release(id) {
    send(id, "release", undefined, (req) => `Released ${label(req)}.`);
  }

  function selectedId() {
    const list = pending();
    if (state.selected && list.some((r) => r.id === state.selected)) return state.selected;
    return list.length ? list[0].id : null;
  }

  function onKey(event) {
    if (!state.connected) return;
    if (event.altKey || event.ctrlKey || event.metaKey || event.shiftKey) return;
    const action = KEYS[event.key];
    if (action === undefined) return;
    const target = event.target;
    if (target instanceof Element && target.closest("input, textarea, select, [contenteditable]")) {
      return; // the arrows move the caret there
    }
    const id = selectedId();
    if (!id) return;
    const entry = state.requests.get(id);
    if (entry && isCommand(entry.req)) return; // a command is typed, not an arrow
    event.preventDefault();
    if (event.repeat) return; // a held key answers once
    answer(id, action);
  }

  // --- drawing the robot's view ----------------------------------------------------------

  function policyInfo(name) {
    if (!state.policies.has(name)) {
      const found = api("GET", `/policies/${encodeURIComponent(name)}`)
        .then((r) => (r.ok && r.data ? r.data : null))
        .catch(() => null)
        .then((info) => {
          if (info === null) state.policies.delete(name); // ask again for the next request
          return info;
        });
      state.policies.set(name, found);
    }
    return state.policies.get(name);
  }

  function isWhole(x) {
    return Number.isInteger(x);
  }

  function isCommand(req) {
    return Array.isArray(req.suggested_action); // a policy with continuous actions
  }

  function cell(kind, title, extra) {
    const classes = `cell cell-${kind.name}${extra ? ` ${extra}` : ""}`;
    return el("td", { className: classes, title }, [
      el("span", { "aria-hidden": "true", text: kind.glyph }),
      el("span", { className: "sr-only", text: title }),
    ]);
  }

  function gridTable(kind, caption, colHeads, rowHeads, cellAt) {
    const head = el("tr", {}, [el("td", { className: "corner" })]);
    for (const h of colHeads) head.append(el("th", { scope: "col", text: h }));
    const body = el("tbody");
    rowHeads.forEach((h, r) => {
      const row = el("tr", {}, [el("th", { scope: "row", text: h })]);
      colHeads.forEach((_, c) => row.append(cellAt(r, c)));
      body.append(row);
    });
    return el("table", { className: `grid grid-${kind}` }, [
      el("caption", { text: caption }),
      el("thead", {}, [head]),
      body,
    ]);
  }

  function drawPosition(world, obs) {
    const lines = String(world.map).split(/\r?\n/);
    const [row, col] = obs;
    const range = (n) => Array.from({ length: n }, (_, i) => String(i));
    const caption = `The ${world.name} map: the robot (R) is at row ${row}, column ${col}`;
    return gridTable("map", caption, range(world.cols), range(world.rows), (r, c) => {
      const kind = MAP_CELLS[(lines[r] || "")[c]] || MAP_CELLS["."];
      if (r === row && c === col) {
        return cell(
          { name: "robot", glyph: "R" },
          `row ${r}, column ${c}: the robot, on ${kind.name}`,
        );
      }
      return cell(kind, `row ${r}, column ${c}: ${kind.name}`);
    });
  }

  function offsetText(n, minus, plus) {
    if (n === 0) return "";
    return `${Math.abs(n)} ${n < 0 ? minus : plus}`;
  }

  function drawWindow(obs) {
    const size = obs.length;
    const mid = Math.floor(size / 2);
    const heads = Array.from({ length: size }, (_, i) =>
      i === mid ? "0" : `${i < mid ? "−" : "+"}${Math.abs(i - mid)}`,
    );
    const caption = `What the robot (R, in the centre) sees around it, ${size} by ${size}`;
    return gridTable("window", caption, heads, heads, (r, c) => {
      const kind = WINDOW_CELLS[String(obs[r][c])] || { name: `code ${obs[r][c]}`, glyph: "?" };
      const where =
        [offsetText(r - mid, "up", "down"), offsetText(c - mid, "left", "right")]
          .filter(Boolean)
          .join(" and ") || "here";
      if (r === mid && c === mid) return cell({ name: "robot", glyph: "R" }, `${where}: the robot`);
      return cell(kind, `${where}: ${kind.name}`);
    });
  }

  function drawRaw(obs) {
    return el("figure", { className: "raw" }, [
      el("figcaption", { text: "The robot's observation" }),
      el("pre", { text: JSON.stringify(obs) }),
    ]);
  }

  function drawView(world, obs) {
    if (world && world.observation === "position" && Array.isArray(obs) && obs.length === 2) {
      const [row, col] = obs;
      if (isWhole(row) && isWhole(col) && row >= 0 && col >= 0) {
        if (row < world.rows && col < world.cols) return drawPosition(world, obs);
      }
    }
    if (world && world.observation === "window" && Array.isArray(obs) && obs.length % 2 === 1) {
      const square = obs.every((r) => Array.isArray(r) && r.length === obs.length);
      if (square && obs.every((r) => r.every(isWhole))) return drawWindow(obs);
    }
    return drawRaw(obs);
  }

  // --- the scene's image -------------------------------------------------------------------

  function sceneSlot(req) {
    const img = el("img", { alt: `What the robot of ${label(req)} sees` });
    const caption = el("figcaption");
    const node = el("figure", { className: "scene", hidden: true }, [img, caption]);
    const scene = { node, img, caption, shown: null, url: null, gone: false };
    img.addEventListener("error", () => {
      if (scene.url) caption.textContent = "The robot's image could not be shown.";
    });
    return scene;
  }

  // Shows the request's image, fetched again only when another one was attached.
  async function showScene(scene, req) {
    const image = req.image || null;
    const key = image ? `${image.uploaded_at} ${image.size}` : null;
    if (key === scene.shown) return;
    scene.shown = key;
    if (image === null) {
      scene.node.hidden = true;
      return;
    }
    let blob = null;
    let why = null;
    try {
      const path = `/help-requests/${encodeURIComponent(req.id)}/image`;
      const response = await fetch(apiRoot + path, {
        headers: authorization({ Accept: "image/png, image/jpeg" }),
        cache: "no-store",
        credentials: "omit",
      });
      if (response.ok) blob = await response.blob();
      else why = `HTTP ${response.status}`;
    } catch (err) {
      why = err.message;
    }
    if (scene.gone || scene.shown !== key) return; // the card went, or a newer image came
    dropScene(scene);
    scene.node.hidden = false;
    if (blob === null) {
      scene.img.hidden = true;
      scene.caption.textContent = `The robot's image could not be loaded (${why}).`;
      return;
    }
    scene.url = URL.createObjectURL(blob);
    scene.img.hidden = false;
    scene.img.src = scene.url;
    scene.caption.textContent = `What the robot sees (${image.width} by ${image.height} pixels)`;
  }

  function dropScene(scene) {
    if (scene.url) URL.revokeObjectURL(scene.url);
    scene.url = null;
  }

  // --- the cards -------------------------------------------------------------------------

  function buildCard(req) {
    const n = state.nextDomId++;
    const titleId = `req-${n}-title`;
    const view = el("div", { className: "view" }, [
      el("p", { className: "loading", text: "Loading the map…" }),
    ]);
    policyInfo(req.policy).then((info) =>
      view.replaceChildren(drawView(info && info.world_info, req.observation)),
    );
    const scene = sceneSlot(req);

    const fact = (term, value) => [el("dt", { text: term }), el("dd", {}, [value])];
    const suggestion = el("span");
    const variance = el("span");
    const deadline = el("time", { className: "countdown", datetime: req.deadline });
    const claimedBy = el("span");
    const budget = el("span");
    const qValues = el("span", { className: "q-values" });
    const facts = el("dl", { className: "facts" }, [
      ...fact("Policy", el("span", { text: req.policy })),
      ...fact("Suggestion", suggestion),
      ...fact("Variance", variance),
      ...fact("Time left", deadline),
      ...fact("Claimed by", claimedBy),
      ...fact("Budget left", budget),
      ...fact("Q-values", qValues),
      ...fact("Asked at", el("span", { text: clockTime(req.created_at) })),
    ]);

    const command = isCommand(req) ? commandForm(req, n) : null;
    const buttons = (command ? [] : ACTIONS).map((name, action) => {
      const button = el(
        "button",
        {
          type: "button",
          className: `answer answer-${name}`,
          "data-action": action,
          "aria-keyshortcuts": KEY_NAMES[action],
        },
        [
          el("span", { className: "glyph", "aria-hidden": "true", text: GLYPHS[action] }),
          el("span", { className: "name", text: name[0].toUpperCase() + name.slice(1) }),
          el("span", { className: "badge", text: " suggested" }),
        ],
      );
      button.addEventListener("click", () => {
        if (!isDisabled(button)) answer(req.id, action);
      });
      return button;
    });
    const pad = command
      ? command.node
      : el("div", { className: "pad", role: "group", "aria-label": `Answer ${label(req)}` }, [
          ...buttons,
        ]);
    const claimButton = el("button", { type: "button", className: "secondary claim" }, ["Claim"]);
    claimButton.addEventListener("click", () => {
      if (isDisabled(claimButton)) return;
      const latest = state.requests.get(req.id);
      if (latest && state.me !== null && holder(latest.req) === state.me) release(req.id);
      else claim(req.id);
    });
    const selectedMark = el("span", { className: "selected-mark", text: "selected" });
    const title = el("h3", { id: titleId }, [
      `Session `,
      el("code", { title: req.session_id, text: shortId(req.session_id) }),
      `, step ${req.index} `,
      selectedMark,
    ]);
    const node = el(
      "li",
      { className: "card", "data-id": req.id, tabindex: "-1", "aria-labelledby": titleId },
      [
        title,
        el("div", { className: "card-body" }, [
          scene.node,
          view,
          facts,
          el("div", { className: "actions" }, [
            pad,
            el("div", { className: "claim-row" }, [claimButton]),
          ]),
        ]),
      ],
    );
    node.addEventListener("focusin", () => select(req.id));
    node.addEventListener("click", () => select(req.id));
    return {
      node,
      scene,
      suggestion,
      variance,
      deadline,
      claimedBy,
      budget,
      qValues,
      buttons,
      command,
      claimButton,
    };
  }

  // A command's form: one input a number, its bounds from the policy's action space.
  function commandForm(req, n) {
    const suggested = req.suggested_action;
    const bounds = { low: null, high: null };
    const ranges = suggested.map((_, i) => el("span", { id: `req-${n}-cmd-${i}-range` }));
    const inputs = suggested.map((value, i) =>
      el("input", {
        id: `req-${n}-cmd-${i}`,
        type: "number",
        step: "any",
        inputmode: "decimal",
        value: String(Number(Number(value).toPrecision(6))), // the suggestion, shortened
        "aria-describedby": `req-${n}-cmd-${i}-range`,
      }),
    );
    const rows = inputs.map((input, i) =>
      el("div", { className: "command-row" }, [
        el("label", { for: input.id, text: `Number ${i + 1}` }),
        input,
        el("span", { className: "range" }, [ranges[i]]),
      ]),
    );
    const note = el("p", { className: "help", text: "Your command is held for the whole call." });
    const sendButton = el("button", { type: "submit", className: "send" }, ["Send command"]);
    const form = el(
      "form",
      {
        className: "command",
        method: "post",
        action: "#",
        novalidate: true,
        "aria-label": `Answer ${label(req)} with a command`,
      },
      [
        el("fieldset", {}, [
          el("legend", { text: "Your command, starting from the suggestion" }),
          ...rows,
        ]),
        note,
        sendButton,
      ],
    );
    policyInfo(req.policy).then((info) => {
      const box = info && info.action_space;
      if (!box || box.kind !== "Box") return;
      bounds.low = box.low;
      bounds.high = box.high;
      inputs.forEach((input, i) => {
        input.min = String(box.low[i]);
        input.max = String(box.high[i]);
        const shown = Number(input.value); // a shortened suggestion stays within the bounds
        if (shown < box.low[i] || shown > box.high[i]) {
          input.value = String(Math.min(box.high[i], Math.max(box.low[i], shown)));
        }
        ranges[i].textContent = `from ${formatNumber(box.low[i])} to ${formatNumber(box.high[i])}`;
      });
      const steps = info.call_steps || 1;
      note.textContent =
        `Your command is held for the whole call (${steps} step${steps === 1 ? "" : "s"}); ` +
        `until you answer, the robot holds ${commandText(box.safe || [])}.`;
    });
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      if (isDisabled(sendButton)) return;
      const values = [];
      for (const [i, input] of inputs.entries()) {
        const text = input.value.trim();
        const value = text === "" ? Number.NaN : Number(text);
        let why = null;
        if (!Number.isFinite(value)) why = `Number ${i + 1} must be a number.`;
        else if (bounds.low && value < bounds.low[i]) {
          why = `Number ${i + 1} = ${text} is below its bound ${formatNumber(bounds.low[i])}.`;
        } else if (bounds.high && value > bounds.high[i]) {
          why = `Number ${i + 1} = ${text} is above its bound ${formatNumber(bounds.high[i])}.`;
        }
        if (why !== null) {
          input.setAttribute("aria-invalid", "true");
          announce(why);
          input.focus();
          return;
        }
        input.removeAttribute("aria-invalid");
        values.push(value);
      }
      answer(req.id, values);
    });
    return { node: form, inputs, sendButton };
  }

  function setDisabled(button, off) {
    // aria-disabled, not disabled: a disabled button drops the keyboard focus to the page.
    const value = off ? "true" : "false";
    if (button.getAttribute("aria-disabled") !== value) button.setAttribute("aria-disabled", value);
  }

  function isDisabled(button) {
    return button.getAttribute("aria-disabled") === "true";
  }

  function select(id) {
    if (state.selected === id) return;
    state.selected = id;
    scheduleRender();
  }

  function updateCard(card, req, selected) {
    const busy = state.busy.has(req.id);
    card.node.classList.toggle("selected", selected);
    card.node.classList.toggle("busy", busy);
    card.node.setAttribute("aria-busy", busy ? "true" : "false");
    if (selected) card.node.setAttribute("aria-current", "true");
    else card.node.removeAttribute("aria-current");
    const suggested = req.suggested_action;
    const q = Array.isArray(req.q_values) ? req.q_values : [];
    if (card.command) {
      card.suggestion.textContent = commandText(suggested);
      card.qValues.textContent = q.length ? `${Number(q[0]).toFixed(2)} at the suggestion` : "";
      setDisabled(card.command.sendButton, busy);
    } else {
      const name = req.suggested_action_name || ACTIONS[suggested];
      card.suggestion.textContent = `${name} ${GLYPHS[suggested] || ""}`;
      card.qValues.textContent = q
        .map((v, i) => `${ACTIONS[i]} ${Number(v).toFixed(2)}`)
        .join(", ");
    }
    card.variance.textContent = formatNumber(req.variance);
    card.budget.textContent = String(req.budget_left);
    showScene(card.scene, req);
    card.buttons.forEach((button, action) => {
      button.classList.toggle("suggested", action === suggested);
      setDisabled(button, busy);
    });
    tickCard(card, req);
  }

  // What changes with the clock alone: the time left, and whether a claim still holds.
  function tickCard(card, req) {
    const left = Date.parse(req.deadline) - now();
    card.deadline.textContent = Number.isNaN(left) ? "unknown" : formatLeft(left);
    card.deadline.classList.toggle("urgent", left < URGENT_S * 1000);
    const who = holder(req);
    const mine = who !== null && who === state.me;
    let text = "nobody";
    if (who !== null) {
      const lease = Date.parse(req.lease_expires_at || "") - now();
      text = `${who}${mine ? " (you)" : ""}`;
      if (!Number.isNaN(lease)) text += `, ${formatLeft(lease)} on the claim`;
    }
    if (card.claimedBy.textContent !== text) card.claimedBy.textContent = text;
    const verb = mine ? "Release" : "Claim";
    if (card.claimButton.textContent !== verb) card.claimButton.textContent = verb;
    setDisabled(card.claimButton, state.busy.has(req.id) || (who !== null && !mine));
  }

  function tick() {
    for (const [id, card] of state.cards) {
      const entry = state.requests.get(id);
      if (entry) tickCard(card, entry.req);
    }
    if (pending().length !== state.cards.size) scheduleRender(); // one ran out of time
  }

  function scheduleRender() {
    if (state.renderQueued) return;
    state.renderQueued = true;
    window.setTimeout(render, 0); // one render for a burst of events
  }

  function render() {
    state.renderQueued = false;
    const list = pending();
    const ids = new Set(list.map((r) => r.id));
    const selected = selectedId();
    // Focus in a card that goes: it moves to the card now at its place, not to the page.
    let refocus = null;
    const order = [...ui.list.children];
    for (const [id, card] of state.cards) {
      if (ids.has(id)) continue;
      if (card.node.contains(document.activeElement)) refocus = order.indexOf(card.node);
      card.scene.gone = true;
      dropScene(card.scene);
      card.node.remove();
      state.cards.delete(id);
    }
    // Pending requests only ever join in order of age: existing cards never move (nor lose focus).
    let previous = null;
    for (const req of list) {
      let card = state.cards.get(req.id);
      if (!card) {
        card = buildCard(req);
        state.cards.set(req.id, card);
      }
      updateCard(card, req, req.id === selected);
      const want = previous ? previous.nextSibling : ui.list.firstChild;
      if (card.node !== want) ui.list.insertBefore(card.node, want);
      previous = card.node;
    }
    if (refocus !== null) {
      const next = ui.list.children[Math.min(refocus, ui.list.children.length - 1)];
      (next || ui.heading).focus();
    }
    ui.count.textContent = `(${list.length})`;
    ui.empty.hidden = list.length > 0;
    ui.recentSection.hidden = state.recent.length === 0;
    ui.recent.replaceChildren(
      ...state.recent.map(({ req, text, at }) =>
        el("li", {}, [`${at}: ${req.policy}, ${label(req)}: ${text}`]),
      ),
    );
  }

  // --- the event stream ------------------------------------------------------------------

  function setConnection(text) {
    ui.connection.textContent = text;
  }

  // Parses a text/event-stream body (the WHATWG rules): fields until a blank line, which
  // dispatches the event; lines starting with ":" are comments (keep-alives).
  async function readEvents(body, onEvent, onAlive) {
    const reader = body.getReader();
    const decoder = new TextDecoder();
    let buffer = "";
    let first = true;
    let type = "";
    let data = [];
    const line = (text) => {
      if (text === "") {
        if (data.length) onEvent(type || "message", data.join("\n"));
        type = "";
        data = [];
        return;
      }
      if (text.startsWith(":")) return;
      const colon = text.indexOf(":");
      const field = colon < 0 ? text : text.slice(0, colon);
      let value = colon < 0 ? "" : text.slice(colon + 1);
      if (value.startsWith(" ")) value = value.slice(1);
      if (field === "event") type = value;
      else if (field === "data") data.push(value);
      else if (field === "id" && !value.includes("\0")) state.lastEventId = value;
      else if (field === "retry" && /^\d+$/.test(value)) state.retryMs = Number(value);
    };
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      onAlive();
      buffer += decoder.decode(value, { stream: true });
      if (first && buffer.length) {
        if (buffer.startsWith("\uFEFF")) buffer = buffer.slice(1);
        first = false;
      }
      // A chunk ending in "\r" may be half of "\r\n": keep it for the next chunk.
      const cut = buffer.endsWith("\r") ? buffer.length - 1 : buffer.length;
      const lines = buffer.slice(0, cut).split(/\r\n|\r|\n/);
      buffer = lines.pop() + buffer.slice(cut);
      lines.forEach(line);
    }
  }

  function onEvent(type, data) {
    if (type !== "request") return;
    let req;
    try {
      req = JSON.parse(data);
    } catch {
      return;
    }
    upsert(req, { quiet: !state.liveSince });
  }

  async function openStream() {
    const controller = new AbortController();
    state.stream = controller;
    state.liveSince = null;
    setConnection("Connecting…");
    let silence = null;
    const alive = () => {
      window.clearTimeout(silence);
      silence = window.setTimeout(() => controller.abort(), SILENCE_MS);
    };
    const started = Date.now();
    try {
      const headers = authorization({ Accept: "text/event-stream" });
      if (state.lastEventId) headers["Last-Event-ID"] = state.lastEventId;
      const response = await fetch(`${apiRoot}/help-requests/events`, {
        headers,
        cache: "no-store",
        credentials: "omit",
        signal: controller.signal,
      });
      noteClock(response);
      if (response.status === 401 || response.status === 403) {
        const problem = await response.json().catch(() => null);
        signOut(problemText({ status: response.status, data: problem }, "The key was refused"));
        return;
      }
      if (!response.ok || !response.body) throw new Error(`HTTP ${response.status}`);
      setConnection("Live");
      if (state.dropped) announce("Back online: following the help requests again.");
      state.dropped = false;
      alive();
      // What happened while no stream was open: whatever the listing no longer has is gone.
      const since = state.seq;
      api("GET", LISTING)
        .then((r) => {
          if (r.ok && r.data && state.stream === controller) reconcile(r.data.requests, since);
        })
        .catch(() => {});
      state.liveSince = Date.now();
      await readEvents(response.body, onEvent, alive);
    } catch {
      // a network error or an abort: reconnect below, unless we were told to stop
    } finally {
      window.clearTimeout(silence);
    }
    if (state.stream !== controller || !state.connected) return; // signed out, or replaced
    if (Date.now() - started > STABLE_MS) state.backoffMs = BACKOFF_MIN_MS;
    const wait = Math.max(state.retryMs ?? 0, state.backoffMs); // the server's retry: is a floor
    const jittered = Math.round(wait * (0.8 + 0.4 * Math.random()));
    state.backoffMs = Math.min(BACKOFF_MAX_MS, state.backoffMs * 2);
    if (!state.dropped) announce("The connection to the service dropped; reconnecting.");
    state.dropped = true;
    setConnection(`Reconnecting in ${Math.max(1, Math.round(jittered / 1000))} s…`);
    state.reconnectTimer = window.setTimeout(() => {
      state.reconnectTimer = null;
      if (state.connected && state.stream === controller) openStream();
    }, jittered);
  }

  // --- signing in and out ----------------------------------------------------------------

  // Follows the requests with `key` (null: none, a service without keys), once a listing has
  // accepted it; false (and said why) where it did not.
  async function connect(key, { focus = true } = {}) {
    state.key = key;
    let result;
    try {
      result = await api("GET", LISTING);
    } catch (err) {
      state.key = null;
      announce(`The service could not be reached: ${err.message}`);
      return false;
    }
    if (!result.ok) {
      state.key = null;
      if (key === null && result.status === 401) {
        showSignIn("The service now asks for a key: sign in with an expert API key.");
      } else {
        const what = key === null ? "The listing was refused" : "The key was refused";
        announce(problemText(result, what));
      }
      return false;
    }
    ui.key.value = "";
    ui.login.hidden = true;
    ui.queue.hidden = false;
    ui.bar.hidden = false;
    ui.signOut.hidden = key === null; // nothing to sign out of without a key
    state.connected = true;
    merge(result.data && result.data.requests);
    const n = pending().length;
    const waitingText = `${n} request${n === 1 ? "" : "s"} waiting.`;
    announce(`${key === null ? "Connected" : "Signed in"}. ${waitingText}`);
    if (focus) ui.heading.focus();
    state.tickTimer = window.setInterval(tick, 1000);
    openStream();
    return true;
  }

  async function signIn(event) {
    event.preventDefault();
    const key = ui.key.value.trim();
    if (!key) {
      announce("Enter an expert API key.");
      ui.key.focus();
      return;
    }
    ui.signIn.disabled = true;
    announce("Checking the key…");
    let ok;
    try {
      ok = await connect(key);
    } finally {
      ui.signIn.disabled = false;
    }
    if (!ok) {
      ui.key.focus();
      ui.key.select();
    }
  }

  // Without keys: connect at once, and again after a while if the service cannot be reached.
  async function connectKeyless(waitMs = BACKOFF_MIN_MS) {
    if (state.connected || !ui.login.hidden) return;
    if (await connect(null, { focus: false })) return;
    if (!ui.login.hidden) return; // it asks for a key now
    const next = Math.min(BACKOFF_MAX_MS, waitMs * 2);
    state.reconnectTimer = window.setTimeout(() => connectKeyless(next), waitMs);
  }

  function showSignIn(message) {
    ui.queue.hidden = true;
    ui.bar.hidden = true;
    ui.login.hidden = false;
    announce(message);
    ui.key.focus();
  }

  function signOut(message) {
    const controller = state.stream;
    state.key = null;
    state.connected = false;
    state.me = null;
    state.stream = null;
    if (controller) controller.abort();
    window.clearTimeout(state.reconnectTimer);
    window.clearInterval(state.tickTimer);
    state.reconnectTimer = state.tickTimer = null;
    state.requests.clear();
    state.policies.clear();
    state.recent = [];
    state.selected = null;
    state.lastEventId = null;
    state.retryMs = null;
    state.dropped = false;
    state.backoffMs = BACKOFF_MIN_MS;
    render();
    setConnection("Not connected");
    showSignIn(typeof message === "string" ? message : "Signed out.");
  }

  ui.form.addEventListener("submit", signIn);
  ui.signOut.addEventListener("click", () => signOut());
  document.addEventListener("keydown", onKey);
  if (KEYLESS) connectKeyless();
})();
