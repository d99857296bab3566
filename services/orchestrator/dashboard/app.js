/* Debate2Create dashboard: plain JavaScript, no dependencies, no network beyond this service's API.
 *
 * Views (hash routes): #/ runs list and new-run form; #/runs/<id> a run (history, parallel coordinates,
 * parameter importance, a filterable candidate table, exports); #/candidates/<id> a candidate (its video);
 * #/compare/<id>,<id>,... runs side by side. Charts are SVG drawn here (no plotting library).
 * Every text that comes from the API (LLM-written descriptions, reward code) is inserted as text, never
 * as HTML. The views poll every 2 s with If-None-Match and redraw only when an ETag changed.
 * With a service token, open the dashboard as /#token=<token> once (kept in this tab's sessionStorage)
 * or use the "API token" button; images and downloads go through fetch() so they carry the token too.
 */
"use strict";

const POLL_MS = 2000;
const cache = new Map(); // path -> {etag, data}
const blobs = new Map(); // image path -> object URL
const state = { sort: { key: "s", asc: false }, round: null, roundPinned: false, route: null, openKeys: new Set(),
  specSchema: null, compare: new Set(),
  filter: { text: "", state: "", round: "", minS: "", hideNoise: false } };
let pollTimer = null;

// ---- tokens ------------------------------------------------------------------------------------
(function takeTokenFromHash() {
  const match = location.hash.match(/(?:^#|&)token=([^&]+)/);
  if (match) {
    sessionStorage.setItem("d2c-token", decodeURIComponent(match[1]));
    history.replaceState(null, "", location.pathname + "#/");
  }
})();
function token() { return sessionStorage.getItem("d2c-token") || ""; }
function headers(extra) {
  const h = Object.assign({}, extra || {});
  if (token()) h["Authorization"] = "Bearer " + token();
  return h;
}

// ---- DOM helpers -------------------------------------------------------------------------------
function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") el.className = v;
    else if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k === "style") el.style.cssText = v; // CSSOM: allowed by the CSP (style attributes are not)
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}
function svg(tag, attrs, ...children) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, v);
  for (const c of children.flat()) if (c) el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return el;
}
const fmt = (x, digits = 1) => (x === null || x === undefined ? "–" : Number(x).toFixed(digits));
const fmtInt = (x) => (x === null || x === undefined ? "–" : Number(x).toLocaleString("en-US"));
// "1 round", "4 designs": a count with its noun (the CLI's shared/wording.py does the same).
const counted = (n, noun) => `${n} ${noun}${n === 1 ? "" : "s"}`;
const fmtSeconds = (x) => (x === null || x === undefined ? "–" : x < 90 ? `${Math.round(x)} s` : `${Math.round(x / 60)} min`);

// The latest progress event of each candidate of the current round (RunDetail.training_progress): phase with
// its elapsed time (compiling ticks too), steps, steps/s and ETA while training, "cache hit" when the
// persistent compilation cache served the program.
function trainingProgressPanel(items) {
  if (!items || !items.length) return null;
  const rows = items.map((p) => h("tr", { dataset: { candidate: p.candidate_id, phase: p.phase } },
    h("td", { class: "mono" }, p.candidate_id),
    h("td", {}, p.phase, p.cache_hit ? h("span", { class: "small muted" }, " (cache hit)") : null),
    h("td", { class: "num" }, fmtSeconds(p.elapsed_s)),
    h("td", { class: "num" }, `${fmtInt(p.steps)} / ${fmtInt(p.total_steps)}`),
    h("td", { class: "num" }, p.steps_per_second ? fmtInt(Math.round(p.steps_per_second)) : "–"),
    h("td", { class: "num" }, fmtSeconds(p.eta_s))));
  return h("div", { class: "panel", id: "training-progress" }, h("h2", {}, "Training now"),
    h("table", {}, h("thead", {}, h("tr", {}, ["candidate", "phase", "elapsed", "steps", "steps/s", "ETA"].map((c) => h("th", {}, c)))),
      h("tbody", {}, rows)));
}
const shortId = (id, runId) => (runId && id.startsWith(runId + "-") ? id.slice(runId.length + 1) : id);
const badge = (s) => h("span", { class: "badge " + s, "data-state": s }, s);
// S with its spread over evaluation episodes, and the warning when it is within noise of the untrained policy.
function sPm(s, std, digits = 1) {
  if (s === null || s === undefined) return "–";
  return std === null || std === undefined ? fmt(s, digits) : `${fmt(s, digits)} ± ${fmt(std, digits)}`;
}
function noiseFlag(c) {
  if (!c || c.near_untrained !== true) return null;
  return h("span", { class: "flag", title: `S − S_untrained (${fmt(c.s)} − ${fmt(c.s_untrained)}) is within one ` +
    `standard deviation (${fmt(c.s_std)}): training did not beat the untrained policy beyond noise` }, "≈ untrained");
}
// Colour of a value in [0, 1] on a perceptual (viridis-like) ramp.
function ramp(t) {
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 0)) * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x)), f = x - i;
  const c = stops[i].map((v, k) => Math.round(v + (stops[i + 1][k] - v) * f));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}
function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return d.toLocaleString("en-GB", { hour12: false });
}
function progressBar(fraction) {
  return h("div", { class: "progress", title: Math.round(fraction * 100) + " %" },
    h("div", { style: `width:${Math.round(fraction * 100)}%` }));
}

// ---- the API -----------------------------------------------------------------------------------
class ApiError extends Error {
  constructor(status, body) {
    super((body && body.message) || `HTTP ${status}`);
    this.status = status;
    this.body = body;
  }
}
function setConnection(ok, text) {
  const el = document.getElementById("connection");
  el.textContent = text;
  el.className = "connection" + (ok ? "" : " down");
}
async function get(path) {
  const known = cache.get(path);
  const res = await fetch(path, { headers: headers(known ? { "If-None-Match": known.etag } : {}), cache: "no-store" });
  if (res.status === 304 && known) return { data: known.data, changed: false };
  const body = await res.json().catch(() => null);
  if (!res.ok) throw new ApiError(res.status, body);
  const etag = res.headers.get("ETag");
  if (etag) cache.set(path, { etag, data: body });
  return { data: body, changed: true };
}
async function post(path, body) {
  const res = await fetch(path, {
    method: "POST", cache: "no-store",
    headers: headers({ "Content-Type": "application/json" }),
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const data = await res.json().catch(() => null);
  if (!res.ok) throw new ApiError(res.status, data);
  return data;
}
function image(path, cls, alt) {
  const img = h("img", { class: cls, alt: alt || "design", "data-src": path });
  if (blobs.has(path)) { img.src = blobs.get(path); return img; }
  fetch(path, { headers: headers() }).then((r) => (r.ok ? r.blob() : null)).then((b) => {
    if (!b) { img.alt = "no picture"; return; }
    const url = URL.createObjectURL(b);
    blobs.set(path, url);
    img.src = url;
  }).catch(() => { img.alt = "no picture"; });
  return img;
}
function video(path, cls, label) {
  const el = h("video", { class: cls, controls: true, loop: true, autoplay: true, playsinline: true,
    "data-src": path, "aria-label": label || "rollout video" });
  el.muted = true; // autoplay needs it
  const attach = (url) => { el.src = url; el.play().catch(() => {}); };
  if (blobs.has(path)) { attach(blobs.get(path)); return el; }
  fetch(path, { headers: headers() }).then((r) => (r.ok ? r.blob() : null)).then((b) => {
    if (!b) { el.replaceWith(h("p", { class: "muted" }, "the video cannot be loaded")); return; }
    const url = URL.createObjectURL(b);
    blobs.set(path, url);
    attach(url);
  }).catch(() => {});
  return el;
}
function videoBlock(v, label) {
  if (!v) return h("p", { class: "muted", id: "video-status" }, "no video (not trained yet, or videos are switched off)");
  if (!v.ok) return h("p", { class: "muted", id: "video-status" }, "no video: " + (v.error || "rendering failed"));
  return h("div", {}, video(v.video_url, "rollout", label),
    h("div", { class: "small muted", id: "video-status" },
      `deterministic evaluation episode: ${v.episode_steps} steps, ${v.frames} frames at ${fmt(v.fps, 1)} fps, ` +
      `${v.width}×${v.height}`));
}
async function download(url, name) {
  const res = await fetch(url, { headers: headers() });
  if (!res.ok) { alert(`download failed: HTTP ${res.status}`); return; }
  const a = h("a", { href: URL.createObjectURL(await res.blob()), download: name });
  document.body.append(a);
  a.click();
  a.remove();
}

// ---- rendering and polling ---------------------------------------------------------------------
const view = () => document.getElementById("view");
function keepOpen(root) {
  root.querySelectorAll("details[data-key]").forEach((d) => {
    if (state.openKeys.has(d.dataset.key)) d.open = true;
    d.addEventListener("toggle", () => (d.open ? state.openKeys.add(d.dataset.key) : state.openKeys.delete(d.dataset.key)));
  });
}
function show(...nodes) {
  const root = view();
  const y = window.scrollY;
  const active = document.activeElement && document.activeElement.id ? document.activeElement : null;
  const caret = active && typeof active.selectionStart === "number" ? active.selectionStart : null;
  root.replaceChildren(...nodes);
  keepOpen(root);
  if (active) { // a redraw while typing in a filter keeps the caret where it was
    const again = document.getElementById(active.id);
    if (again && again !== active) {
      again.focus();
      if (caret !== null && typeof again.setSelectionRange === "function") {
        try { again.setSelectionRange(caret, caret); } catch (e) { /* not a text input */ }
      }
    }
  }
  window.scrollTo(0, y);
}
function showError(err) {
  if (err instanceof ApiError && err.status === 401) {
    show(tokenForm("This service needs its API token."));
    return;
  }
  show(h("div", { class: "error-box" }, err.message || String(err)));
}
function tokenForm(reason) {
  const input = h("input", { type: "password", placeholder: "D2C_API_TOKEN", size: 40, id: "token-input" });
  return h("div", { class: "panel" }, h("h2", {}, "API token"), h("p", { class: "muted" }, reason),
    h("form", {
      class: "new-run", onsubmit: (e) => {
        e.preventDefault();
        sessionStorage.setItem("d2c-token", input.value.trim());
        cache.clear();
        route();
      },
    }, input, h("button", { class: "primary", type: "submit" }, "Use token")));
}

async function route() {
  clearTimeout(pollTimer);
  const hash = location.hash || "#/";
  let m;
  let page;
  if ((m = hash.match(/^#\/runs\/([^/]+)$/))) page = { name: "run", id: decodeURIComponent(m[1]) };
  else if ((m = hash.match(/^#\/candidates\/([^/]+)$/))) page = { name: "candidate", id: decodeURIComponent(m[1]) };
  else if ((m = hash.match(/^#\/compare\/([^/]+)$/))) page = { name: "compare", id: decodeURIComponent(m[1]) };
  else page = { name: "runs" };
  const fresh = !state.route || state.route.name !== page.name || state.route.id !== page.id;
  state.route = page;
  if (fresh) { state.round = null; state.roundPinned = false; state.openKeys.clear(); }
  await tick(true);
}
async function tick(force) {
  const page = state.route;
  try {
    if (page.name === "runs") await runsPage(force);
    else if (page.name === "run") await runPage(page.id, force);
    else if (page.name === "compare") await comparePage(page.id.split(",").filter(Boolean), force);
    else await candidatePage(page.id, force);
    setConnection(true, "live · " + new Date().toLocaleTimeString("en-GB", { hour12: false }));
  } catch (err) {
    if (err instanceof TypeError) setConnection(false, "service unreachable, retrying…");
    else showError(err);
  }
  if (state.route === page) { // one pending poll, however many redraws (sorting, filtering) ran meanwhile
    clearTimeout(pollTimer);
    pollTimer = setTimeout(() => tick(false), POLL_MS);
  }
}

// ---- #/ : runs ---------------------------------------------------------------------------------
async function specSchema() {
  if (state.specSchema) return state.specSchema;
  const { data } = await get("/openapi.json");
  const schemas = data.components.schemas;
  state.specSchema = { props: schemas.RunCreate.properties, methods: (schemas.Method || {}).enum };
  return state.specSchema;
}
function newRunForm(schema) {
  const props = schema.props;
  const enumOf = (p) => (p.enum || (p.anyOf || []).flatMap((x) => x.enum || []) || []);
  const methodEnum = schema.methods;
  const field = (name, input) => h("label", {}, name, input);
  const select = (name, options, value) => h("select", { name, id: "run-" + name },
    options.map((o) => h("option", { value: o, selected: o === value }, o)));
  const number = (name, value, min, max) => h("input", { type: "number", name, id: "run-" + name, value, min, max });
  const methods = methodEnum || ["d2c", "zero_shot", "single_agent", "thesis_only", "no_judges", "default"];
  const message = h("div", {});
  const form = h("form", { class: "new-run", id: "new-run" },
    field("task", select("task", enumOf(props.task), "swimmer")),
    field("method", select("method", methods, "d2c")),
    field("rounds", number("rounds", 2, 1, 100)),
    field("designs", number("designs", 2, 1, 64)),
    field("rewards", number("rewards", 1, 1, 64)),
    field("budget", select("budget", enumOf(props.budget), "smoke")),
    field("llm", h("input", { name: "llm", id: "run-llm", value: "offline", size: 18 })),
    field("seed", number("seed", 0, 0, 2147483647)),
    h("button", { class: "primary", type: "submit", id: "submit-run" }, "Start run"));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const fd = new FormData(form);
    const body = {};
    for (const [k, v] of fd.entries()) body[k] = ["rounds", "designs", "rewards", "seed"].includes(k) ? Number(v) : v;
    try {
      const run = await post("/api/runs", body);
      location.hash = "#/runs/" + encodeURIComponent(run.id);
    } catch (err) {
      message.replaceChildren(h("div", { class: "error-box", id: "submit-error" }, err.message));
    }
  });
  return h("div", {}, form, message);
}
async function runsPage(force) {
  const [{ data: page, changed }, schema] = await Promise.all([get("/api/runs?limit=100"), specSchema()]);
  if (!changed && !force) return false;
  const compareButton = h("button", { class: "secondary", id: "compare-runs", disabled: state.compare.size < 2,
    onclick: () => (location.hash = "#/compare/" + [...state.compare].map(encodeURIComponent).join(",")) },
  `Compare selected (${state.compare.size})`);
  const pick = (r) => h("input", { type: "checkbox", class: "compare-pick", "aria-label": "compare " + r.id,
    dataset: { run: r.id }, checked: state.compare.has(r.id),
    onclick: (e) => e.stopPropagation(),
    onchange: (e) => {
      if (e.target.checked) state.compare.add(r.id); else state.compare.delete(r.id);
      compareButton.disabled = state.compare.size < 2;
      compareButton.textContent = `Compare selected (${state.compare.size})`;
    } });
  const rows = page.items.map((r) => h("tr", { class: "clickable", dataset: { run: r.id },
      onclick: () => (location.hash = "#/runs/" + encodeURIComponent(r.id)) },
    h("td", {}, pick(r)),
    h("td", { class: "mono" }, h("a", { href: "#/runs/" + encodeURIComponent(r.id) }, r.id)),
    h("td", {}, badge(r.state)),
    h("td", {}, r.task), h("td", {}, r.method),
    h("td", {}, `${r.rounds} × ${r.designs} × ${r.rewards}`), h("td", {}, r.budget), h("td", { class: "mono" }, r.llm),
    h("td", {}, progressBar(r.progress.fraction),
      h("span", { class: "small muted" }, `${r.progress.candidates_done}/${r.progress.candidate_budget}` +
        (r.progress.phase ? ` · r${r.progress.round} ${r.progress.phase}` : ""))),
    h("td", { class: "num best-s" }, sPm(r.best_s, r.best_s_std)), h("td", { class: "small" }, when(r.created_at))));
  show(
    h("div", { class: "panel" }, h("h2", {}, "New run"), newRunForm(schema)),
    h("div", { class: "panel" }, h("span", { class: "actions" }, compareButton), h("h2", {}, `Runs (${page.total})`),
      page.items.length === 0 ? h("p", { class: "muted" }, "No runs yet.") :
        h("table", { id: "runs-table" }, h("thead", {}, h("tr", {},
          ["", "run", "state", "task", "method", "rounds × designs × rewards", "budget", "LLM", "progress", "best S ± std",
            "created"].map((t) => h("th", { class: t === "best S ± std" ? "num" : "" }, t)))),
        h("tbody", {}, rows))));
  return true;
}

// ---- #/compare/<id>,<id> ------------------------------------------------------------------------------
const SERIES_COLOURS = ["#2f6fdb", "#d9480f", "#2b8a3e", "#862e9c", "#c2255c", "#0b7285", "#5c940d", "#e67700"];
function frame(id, label, W, H, x0, x1, y0, y1, xlabel, ylabel, xticks) {
  const L = 62, R = 16, T = 14, B = 34;
  const chart = svg("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, id, role: "img", "aria-label": label });
  if (y1 - y0 < 1e-9) { y0 -= Math.abs(y0) * 0.1 + 1; y1 += Math.abs(y1) * 0.1 + 1; }
  const pad = (y1 - y0) * 0.08; y0 -= pad; y1 += pad;
  if (x1 - x0 < 1e-9) { x0 -= 1; x1 += 1; }
  const X = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const Y = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  for (let i = 0; i <= 4; i++) {
    const v = y0 + ((y1 - y0) * i) / 4;
    chart.append(svg("line", { class: "grid-line", x1: L, x2: W - R, y1: Y(v), y2: Y(v) }),
      svg("text", { x: L - 6, y: Y(v) + 4, "text-anchor": "end" }, v.toPrecision(4)));
  }
  for (const t of xticks || []) chart.append(svg("text", { x: X(t.x), y: H - B + 16, "text-anchor": "middle" }, t.label));
  chart.append(svg("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }),
    svg("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }),
    svg("text", { x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle" }, xlabel),
    svg("text", { x: 12, y: (T + H - B) / 2, transform: `rotate(-90 12 ${(T + H - B) / 2})`, "text-anchor": "middle" },
      ylabel));
  return { chart, X, Y, top: T, bottom: H - B, left: L, right: W - R };
}
function compareChart(runs) {
  const W = 760, H = 260;
  const series = runs.map((r) => r.detail.best_per_round.filter((b) => b.best_so_far !== null)
    .map((b) => ({ x: b.round, y: b.best_so_far })));
  const all = series.flat();
  if (!all.length) return svg("svg", { class: "chart", id: "compare-chart", viewBox: `0 0 ${W} ${H}` },
    svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no scored candidate in these runs yet"));
  const rounds = [...new Set(all.map((p) => p.x))].sort((a, b) => a - b);
  const f = frame("compare-chart", "best-so-far S per round, one line per run", W, H, Math.min(...rounds),
    Math.max(...rounds), Math.min(...all.map((p) => p.y)), Math.max(...all.map((p) => p.y)), "round", "best S so far",
    rounds.map((k) => ({ x: k, label: String(k) })));
  series.forEach((pts, i) => {
    const colour = SERIES_COLOURS[i % SERIES_COLOURS.length];
    const g = svg("g", { class: "run-series", "data-run": runs[i].detail.id });
    g.append(svg("polyline", { fill: "none", stroke: colour, "stroke-width": 2,
      points: pts.map((p) => `${f.X(p.x)},${f.Y(p.y)}`).join(" ") }));
    for (const p of pts) g.append(svg("circle", { cx: f.X(p.x), cy: f.Y(p.y), r: 3.5, fill: colour },
      svg("title", {}, `${runs[i].detail.id} round ${p.x}: best S ${p.y.toFixed(1)}`)));
    f.chart.append(g);
  });
  return f.chart;
}
async function comparePage(ids, force) {
  if (ids.length === 0) { show(h("p", {}, "Pick runs to compare on ", h("a", { href: "#/" }, "the runs list"), ".")); return true; }
  const got = await Promise.all(ids.map((id) => Promise.all([get("/api/runs/" + encodeURIComponent(id)),
    get("/api/runs/" + encodeURIComponent(id) + "/archive")])));
  if (!force && !got.some(([d, a]) => d.changed || a.changed)) return false;
  const runs = got.map(([d, a]) => ({ detail: d.data, archive: a.data }));
  const rows = runs.map((r, i) => {
    const d = r.detail, scored = r.archive.candidates.filter((c) => c.s !== null);
    const noisy = scored.filter((c) => c.near_untrained === true).length;
    return h("tr", { dataset: { run: d.id } },
      h("td", {}, h("span", { class: "swatch", style: `background:${SERIES_COLOURS[i % SERIES_COLOURS.length]}` })),
      h("td", { class: "mono" }, h("a", { href: "#/runs/" + encodeURIComponent(d.id) }, d.id)),
      h("td", {}, badge(d.state)), h("td", {}, d.task), h("td", {}, d.method), h("td", {}, d.budget),
      h("td", { class: "mono" }, d.llm), h("td", { class: "num" }, d.seed),
      h("td", { class: "num" }, `${scored.length}/${r.archive.candidates.length}`),
      h("td", { class: "num best-s" }, d.best ? sPm(d.best.s, d.best.s_std) : "–", " ", noiseFlag(d.best)),
      h("td", { class: "num" }, noisy), h("td", { class: "num" }, "$" + d.llm_usage.cost_usd.toFixed(4)));
  });
  const tasks = new Set(runs.map((r) => r.detail.task));
  show(h("p", {}, h("a", { href: "#/" }, "← all runs")),
    h("div", { class: "panel" }, h("h1", {}, `Comparing ${runs.length} runs`),
      tasks.size > 1 ? h("div", { class: "notice" }, "These runs are on different tasks: their S are not comparable.") : null,
      h("table", { id: "compare-table" }, h("thead", {}, h("tr", {}, ["", "run", "state", "task", "method", "budget", "LLM",
        "seed", "scored", "best S ± std", "≈ untrained", "LLM cost"].map((t) => h("th", {}, t)))), h("tbody", {}, rows))),
    h("div", { class: "panel" }, h("h2", {}, "Best-so-far S per round"), compareChart(runs)));
  return true;
}

// ---- #/runs/<id> ---------------------------------------------------------------------------------
function bestChart(points) {
  const W = 560, H = 220, L = 62, R = 16, T = 14, B = 34;
  const chart = svg("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, id: "best-chart", role: "img",
    "aria-label": "best-so-far S per round" });
  const pts = points.filter((p) => p.y !== null && p.y !== undefined);
  if (pts.length === 0) {
    chart.append(svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no scored candidate yet"));
    return chart;
  }
  const xs = points.map((p) => p.x);
  const x0 = xs.length > 1 ? Math.min(...xs) : xs[0] - 1, x1 = xs.length > 1 ? Math.max(...xs) : xs[0] + 1;
  let y0 = Math.min(...pts.map((p) => p.y)), y1 = Math.max(...pts.map((p) => p.y));
  if (y1 - y0 < 1e-9) { y0 -= Math.abs(y0) * 0.1 + 1; y1 += Math.abs(y1) * 0.1 + 1; }
  const pad = (y1 - y0) * 0.08; y0 -= pad; y1 += pad;
  const X = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const Y = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  for (let i = 0; i <= 4; i++) {
    const v = y0 + ((y1 - y0) * i) / 4;
    chart.append(svg("line", { class: "grid-line", x1: L, x2: W - R, y1: Y(v), y2: Y(v) }),
      svg("text", { x: L - 6, y: Y(v) + 4, "text-anchor": "end" }, v.toPrecision(4)));
  }
  for (const x of xs) chart.append(svg("text", { x: X(x), y: H - B + 16, "text-anchor": "middle" }, String(x)));
  chart.append(svg("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }),
    svg("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }),
    svg("text", { x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle" }, "round"),
    svg("text", { x: 12, y: (T + H - B) / 2, transform: `rotate(-90 12 ${(T + H - B) / 2})`, "text-anchor": "middle" },
      "best S so far"));
  chart.append(svg("polyline", { class: "series", points: pts.map((p) => `${X(p.x)},${Y(p.y)}`).join(" ") }));
  for (const p of pts) chart.append(svg("circle", { class: "dot", cx: X(p.x), cy: Y(p.y), r: 3.5 },
    svg("title", {}, `round ${p.x}: S = ${p.y.toFixed(1)}`)));
  return chart;
}
function paramsText(params, names) {
  return params.map((v, i) => `${names[i] || "p" + (i + 1)}=${Number(v).toPrecision(3)}`).join("  ");
}
const COLUMNS = [
  { key: "picture", label: "design", sortable: false },
  { key: "id", label: "candidate" },
  { key: "round", label: "round", num: true },
  { key: "state", label: "state" },
  { key: "s", label: "S", num: true },
  { key: "s_std", label: "± std", num: true },
  { key: "s_3d", label: "S_3d", num: true },
  // Robustness under domain randomisation (issue #20): S_p10 and S_p10 / S; ◆ marks the run's Pareto front.
  { key: "s_p10", label: "S_p10", num: true, get: (c) => (c.robustness ? c.robustness.s_p10 : null) },
  { key: "robustness", label: "robust.", num: true, get: (c) => (c.robustness ? c.robustness.robustness : null) },
  { key: "params", label: "parameters", sortable: false },
  { key: "reward_summary", label: "reward" },
];
function sortCandidates(list) {
  const { key, asc } = state.sort;
  const column = COLUMNS.find((c) => c.key === key);
  const val = column && column.get ? column.get : (c) => c[key];
  return [...list].sort((a, b) => {
    const va = val(a), vb = val(b);
    if (va === vb) return a.id < b.id ? -1 : 1;
    if (va === null || va === undefined) return 1;
    if (vb === null || vb === undefined) return -1;
    const cmp = va < vb ? -1 : 1;
    return asc ? cmp : -cmp;
  });
}
function matchesFilter(c, names) {
  const f = state.filter;
  if (f.state && c.state !== f.state) return false;
  if (f.round && String(c.round) !== f.round) return false;
  if (f.minS !== "" && !(c.s !== null && c.s >= Number(f.minS))) return false;
  if (f.hideNoise && c.near_untrained === true) return false;
  if (f.text) {
    const hay = [c.id, c.reward_summary, c.error || "", c.state, paramsText(c.params, names)].join(" ").toLowerCase();
    if (!f.text.toLowerCase().split(/\s+/).filter(Boolean).every((w) => hay.includes(w))) return false;
  }
  return true;
}
function filterBar(archive) {
  const f = state.filter;
  const set = (key, value) => { state.filter[key] = value; tick(true); };
  const rounds = [...new Set(archive.candidates.map((c) => c.round))].sort((x, y) => x - y);
  const states = [...new Set(archive.candidates.map((c) => c.state))].sort();
  return h("div", { class: "filters", id: "candidate-filters" },
    h("label", {}, "search", h("input", { id: "filter-text", type: "search", value: f.text, placeholder: "id, reward, parameter…",
      oninput: (e) => set("text", e.target.value) })),
    h("label", {}, "state", h("select", { id: "filter-state", onchange: (e) => set("state", e.target.value) },
      h("option", { value: "" }, "any"), states.map((x) => h("option", { value: x, selected: f.state === x }, x)))),
    h("label", {}, "round", h("select", { id: "filter-round", onchange: (e) => set("round", e.target.value) },
      h("option", { value: "" }, "any"), rounds.map((k) => h("option", { value: String(k), selected: f.round === String(k) }, k)))),
    h("label", {}, "S at least", h("input", { id: "filter-min-s", type: "number", step: "any", value: f.minS,
      oninput: (e) => set("minS", e.target.value) })),
    h("label", { class: "check" }, h("input", { id: "filter-noise", type: "checkbox", checked: f.hideNoise,
      onchange: (e) => set("hideNoise", e.target.checked) }), "hide ≈ untrained"));
}
function candidateTable(archive, runId, winners) {
  const head = h("tr", {}, COLUMNS.map((c) => h("th", {
    class: [c.num ? "num" : "", c.sortable === false ? "" : "sortable",
      state.sort.key === c.key ? "sorted" + (state.sort.asc ? " asc" : "") : ""].join(" "),
    dataset: { key: c.key },
    onclick: c.sortable === false ? null : () => {
      state.sort = { key: c.key, asc: state.sort.key === c.key ? !state.sort.asc : c.key === "id" };
      tick(true);
    },
  }, c.label)));
  const front = new Set(archive.pareto_front || []);
  const shown = archive.candidates.filter((c) => matchesFilter(c, archive.parameter_names));
  const rows = sortCandidates(shown).map((c) => h("tr", {
      class: "clickable" + (winners.has(c.id) ? " winner" : ""),
      dataset: { candidate: c.id, state: c.state, nearUntrained: c.near_untrained === true ? "true" : "false" },
      onclick: () => (location.hash = "#/candidates/" + encodeURIComponent(c.id)) },
    h("td", {}, c.state === "succeeded" || c.state === "failed" || c.state === "training" || c.state === "pending" ?
      image(c.picture_url, "thumb", "design of " + c.id) : null),
    h("td", { class: "mono" }, h("a", { href: "#/candidates/" + encodeURIComponent(c.id) }, shortId(c.id, runId)),
      winners.has(c.id) ? h("span", { class: "small muted", title: "round winner" }, " ★") : null,
      front.has(c.id) ? h("span", { class: "small muted pareto", title: "on the Pareto front (S, robustness, efficiency)" }, " ◆") : null),
    h("td", { class: "num" }, c.round),
    h("td", {}, badge(c.state), c.error ? h("div", { class: "small muted" }, c.error.slice(0, 90)) : null),
    h("td", { class: "num" }, fmt(c.s)),
    h("td", { class: "num" }, c.s_std === null || c.s_std === undefined ? "–" : "± " + fmt(c.s_std), " ", noiseFlag(c)),
    h("td", { class: "num" }, fmt(c.s_3d)),
    h("td", { class: "num" }, fmt(c.robustness ? c.robustness.s_p10 : null)),
    h("td", { class: "num" }, c.robustness && c.robustness.robustness !== null ? c.robustness.robustness.toFixed(2) : "–"),
    h("td", { class: "params mono" }, paramsText(c.params, archive.parameter_names)),
    h("td", { class: "reward" }, c.reward_summary)));
  return h("div", {}, filterBar(archive),
    h("p", { class: "small muted", id: "filter-count" }, `showing ${shown.length} of ${archive.candidates.length}`),
    h("table", { id: "candidates-table" }, h("thead", {}, head), h("tbody", {}, rows)));
}
// Every candidate in the order it was proposed (round, design, reward): S ± std, the untrained policy's S, and
// the best S so far (optuna's history plot).
function historyChart(archive, winners) {
  const W = 760, H = 260;
  const order = [...archive.candidates].sort((a, b) => a.round - b.round || a.design_index - b.design_index ||
    a.reward_index - b.reward_index);
  const scored = order.map((c, i) => ({ c, i: i + 1 })).filter((p) => p.c.s !== null);
  if (!scored.length) return svg("svg", { class: "chart", id: "history-chart", viewBox: `0 0 ${W} ${H}` },
    svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no scored candidate yet"));
  const ys = scored.flatMap((p) => [p.c.s - (p.c.s_std || 0), p.c.s + (p.c.s_std || 0)]
    .concat(p.c.s_untrained !== null && p.c.s_untrained !== undefined ? [p.c.s_untrained] : []));
  const roundStarts = [];
  order.forEach((c, i) => { if (i === 0 || order[i - 1].round !== c.round) roundStarts.push({ x: i + 1, label: "r" + c.round }); });
  const f = frame("history-chart", "S of every candidate in proposal order, with the best so far", W, H, 0.5,
    order.length + 0.5, Math.min(...ys), Math.max(...ys), "candidate (in proposal order; r = round start)", "S", roundStarts);
  for (const t of roundStarts.slice(1)) f.chart.append(svg("line", { class: "round-line", x1: f.X(t.x - 0.5),
    x2: f.X(t.x - 0.5), y1: f.top, y2: f.bottom }));
  let best = -Infinity;
  const steps = [];
  for (const p of scored) {
    if (p.c.s > best) best = p.c.s;
    steps.push(`${f.X(p.i)},${f.Y(best)}`);
  }
  f.chart.append(svg("polyline", { class: "series best-line", points: steps.join(" ") }));
  for (const p of scored) {
    const { c, i } = p;
    if (c.s_std) f.chart.append(svg("line", { class: "error-bar", x1: f.X(i), x2: f.X(i), y1: f.Y(c.s - c.s_std), y2: f.Y(c.s + c.s_std) }));
    if (c.s_untrained !== null && c.s_untrained !== undefined) {
      f.chart.append(svg("circle", { class: "untrained-dot", cx: f.X(i), cy: f.Y(c.s_untrained), r: 3 },
        svg("title", {}, `${shortId(c.id, archive.run_id)}: untrained S ${fmt(c.s_untrained)}`)));
    }
    f.chart.append(svg("circle", { class: "dot candidate-dot" + (c.near_untrained ? " noisy" : "") +
      (winners.has(c.id) ? " winner" : ""), cx: f.X(i), cy: f.Y(c.s), r: 4, "data-candidate": c.id },
    svg("title", {}, `${shortId(c.id, archive.run_id)} (round ${c.round}): S ${sPm(c.s, c.s_std)}` +
      (c.s_untrained !== null && c.s_untrained !== undefined ? `, untrained ${fmt(c.s_untrained)}` : ""))));
  }
  return f.chart;
}
// One vertical axis per design parameter (its bounds) and one for S; a line per scored candidate, coloured by S.
function parallelChart(archive) {
  const names = archive.parameter_names, bounds = archive.parameter_bounds || [];
  const W = Math.max(760, 90 * (names.length + 1)), H = 300, T = 26, B = 40, L = 40, R = 40;
  const chart = svg("svg", { class: "chart parallel", viewBox: `0 0 ${W} ${H}`, id: "parallel-chart", role: "img",
    "aria-label": "parallel coordinates of the design parameters and S" });
  const scored = archive.candidates.filter((c) => c.s !== null && c.params.length === names.length);
  if (!scored.length) {
    chart.append(svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no scored candidate yet"));
    return chart;
  }
  const sMin = Math.min(...scored.map((c) => c.s)), sMax = Math.max(...scored.map((c) => c.s));
  const axes = names.map((n, i) => {
    const [lo, hi] = bounds[i] || [Math.min(...scored.map((c) => c.params[i])), Math.max(...scored.map((c) => c.params[i]))];
    return { name: n, lo, hi, value: (c) => c.params[i] };
  }).concat([{ name: "S", lo: sMin, hi: sMax, value: (c) => c.s }]);
  const X = (k) => L + (k * (W - L - R)) / (axes.length - 1);
  const Y = (a, v) => T + (1 - (a.hi - a.lo < 1e-12 ? 0.5 : (v - a.lo) / (a.hi - a.lo))) * (H - T - B);
  const colour = (c) => ramp(sMax - sMin < 1e-12 ? 1 : (c.s - sMin) / (sMax - sMin));
  for (const c of [...scored].sort((a, b) => a.s - b.s)) { // best drawn last, on top
    chart.append(svg("polyline", { class: "pc-line", stroke: colour(c), "data-candidate": c.id,
      points: axes.map((a, k) => `${X(k)},${Y(a, a.value(c))}`).join(" ") },
    svg("title", {}, `${shortId(c.id, archive.run_id)}: S ${sPm(c.s, c.s_std)}`)));
  }
  axes.forEach((a, k) => {
    chart.append(svg("line", { class: "axis pc-axis", x1: X(k), x2: X(k), y1: T, y2: H - B, "data-param": a.name }),
      svg("text", { x: X(k), y: T - 10, "text-anchor": "middle", class: "pc-label" }, a.name),
      svg("text", { x: X(k), y: H - B + 14, "text-anchor": "middle" }, Number(a.lo).toPrecision(3)),
      svg("text", { x: X(k) + 4, y: T + 10, "text-anchor": "start", class: "small-tick" }, Number(a.hi).toPrecision(3)));
  });
  chart.append(svg("text", { x: L, y: H - 6 }, `colour: S from ${fmt(sMin)} (dark) to ${fmt(sMax)} (yellow)`));
  return chart;
}
function importanceChart(imp) {
  if (!imp || !imp.parameters.length) {
    return h("p", { class: "muted", id: "importance-chart" }, imp ? imp.reason : "estimating…");
  }
  const W = 560, rowH = 22, L = 150, R = 60, H = rowH * imp.parameters.length + 30;
  const chart = svg("svg", { class: "chart importance", viewBox: `0 0 ${W} ${H}`, id: "importance-chart", role: "img",
    "aria-label": "parameter importance for S" });
  imp.parameters.forEach((p, i) => {
    const y = 6 + i * rowH, w = p.importance * (W - L - R);
    chart.append(svg("text", { x: L - 8, y: y + 14, "text-anchor": "end" }, p.name),
      svg("rect", { class: "bar", x: L, y, width: Math.max(1, w), height: rowH - 6, "data-param": p.name },
        svg("title", {}, `${p.name}: ${(100 * p.importance).toFixed(1)} %`)),
      svg("text", { x: L + w + 6, y: y + 14 }, (100 * p.importance).toFixed(1) + " %"));
  });
  chart.append(svg("text", { x: L, y: H - 6 }, `random forest (scikit-learn), ${imp.candidates} scored candidates`,
    svg("title", {}, imp.method)));
  return chart;
}
function designCard(d, runId, k, names) {
  return h("div", { class: "card", dataset: { phase: d.phase, index: d.index } },
    d.picture_url ? image(d.picture_url, "thumb", `${d.phase} ${d.index}`) : null,
    h("div", { class: "head" }, h("span", {}, `${d.phase} ${d.index}`),
      d.valid ? h("span", { class: "small muted" }, `${d.attempts} attempt${d.attempts > 1 ? "s" : ""}`) :
        badge("failed")),
    d.params ? h("div", { class: "small mono" }, paramsText(d.params, names)) : null,
    h("p", { class: "small" }, d.description || "–"),
    d.errors.length ? h("details", { dataset: { key: `err-${runId}-${k}-${d.phase}-${d.index}` } },
      h("summary", {}, `validation errors (${d.errors.length})`), h("pre", {}, d.errors.join("\n"))) : null,
    d.critique ? h("div", { class: "critique small" }, h("b", {}, d.phase === "thesis" ? "antithesis: " : "critique: "),
      d.critique) : null);
}
function transcriptView(t, runId) {
  const names = t.parameter_names;
  const judges = t.judges.map((j) => h("div", { class: "judge small" }, h("b", {}, j.persona + " judge: "),
    j.observation || "nothing notable"));
  const rewards = t.rewards.map((r) => h("details", { dataset: { key: `rw-${runId}-${t.round}-${r.design_index}-${r.index}` } },
    h("summary", {}, `reward ${r.design_index}.${r.index} — ${r.valid ? "valid" : "discarded"}, ${r.attempts} attempt(s)` +
      (r.model ? `, ${r.model}` : "")),
    r.source_code ? h("pre", { class: "reward-code" }, r.source_code) : null,
    r.errors.length ? h("pre", {}, r.errors.join("\n\n")) : null));
  return h("div", { id: "transcript", dataset: { round: t.round } },
    h("p", { class: "muted small" }, `phase: ${t.phase}` + (t.winner_id ? ` · winner ${shortId(t.winner_id, runId)}, S = ${fmt(t.best_s)}` : "")),
    t.theses.length ? [h("h3", {}, "Theses and antitheses"), h("div", { class: "debate" }, t.theses.map((d) => designCard(d, runId, t.round, names)))] : null,
    t.syntheses.length ? [h("h3", {}, "Syntheses and critiques"), h("div", { class: "debate" }, t.syntheses.map((d) => designCard(d, runId, t.round, names)))] : null,
    t.rewards.length ? [h("h3", {}, `Reward programs (${t.rewards.length})`), rewards] : null,
    judges.length ? [h("h3", {}, "Judges on the round winner"), h("div", { class: "card" }, judges)] : null);
}
async function runPage(runId, force) {
  const base = "/api/runs/" + encodeURIComponent(runId);
  const [run, arch] = await Promise.all([get(base), get(base + "/archive")]);
  // The importance estimate may take the server a while (its first one loads scikit-learn): it never holds up
  // the page; the last one known is shown and the page redraws when a new one arrives.
  const impPath = base + "/importance";
  if (!state.importancePending) {
    state.importancePending = true;
    get(impPath).then((res) => {
      state.importancePending = false;
      if (res.changed && state.route && state.route.name === "run" && state.route.id === runId) tick(true);
    }).catch(() => { state.importancePending = false; });
  }
  const r = run.data;
  const rounds = r.best_per_round.map((b) => b.round);
  // Follow the newest round until the user picks one.
  if (!state.roundPinned || !rounds.includes(state.round)) state.round = rounds.length ? rounds[rounds.length - 1] : null;
  const tr = state.round !== null ? await get(`${base}/rounds/${state.round}`) : { data: null, changed: false };
  // Read after every await: a redraw the estimate's arrival asked for may have run meanwhile.
  const known = cache.get(impPath);
  const imp = { data: known ? known.data : null, etag: known ? known.etag : null };
  if (!force && !run.changed && !arch.changed && !tr.changed && imp.etag === state.importanceShown) return false;
  state.importanceShown = imp.etag;
  const u = r.llm_usage;
  const winners = new Set(r.best_per_round.map((b) => b.winner_id).filter(Boolean));
  const actions = h("span", { style: "float:right; display:flex; gap:8px" },
    ["queued", "running"].includes(r.state) ? h("button", { class: "secondary", id: "cancel-run", onclick: async () => {
      try { await post(base + "/cancel"); tick(true); } catch (err) { alert(err.message); }
    } }, "Cancel") : null,
    ["failed", "cancelled"].includes(r.state) ? h("button", { class: "secondary", id: "resume-run", onclick: async () => {
      try { await post(base + "/resume"); tick(true); } catch (err) { alert(err.message); }
    } }, "Resume") : null);
  const header = h("div", { class: "panel" }, actions,
    h("h1", { class: "mono" }, r.id, " ", badge(r.state)),
    h("div", { class: "muted" }, `${r.method} on ${r.task} · ${counted(r.rounds, "round")} × ${counted(r.designs, "design")} × ${counted(r.rewards, "reward")} · budget ${r.budget} · LLM ${r.llm} · seed ${r.seed}`),
    r.llm_estimate && r.llm_estimate.requests ? h("div", { class: "small muted", id: "llm-estimate" },
      `estimated LLM use: ${fmtInt(r.llm_estimate.requests)} requests, ≈ ${fmtInt(r.llm_estimate.tokens_in)} tokens in / ` +
      `${fmtInt(r.llm_estimate.tokens_out)} out` + (r.llm_estimate.cost_usd !== null && r.llm_estimate.cost_usd !== undefined ?
        `, ≈ $${r.llm_estimate.cost_usd.toFixed(2)}` : " (price unknown)")) : null,
    r.error ? h("div", { class: "error-box", id: "run-error" }, r.error) : null,
    h("div", { class: "stats" },
      h("div", { class: "stat" }, h("div", { class: "value", id: "run-progress" }, `${r.progress.candidates_done}/${r.progress.candidate_budget}`),
        h("div", { class: "label" }, "candidates trained" + (r.progress.candidates_failed ? ` (${r.progress.candidates_failed} failed)` : "")),
        progressBar(r.progress.fraction)),
      h("div", { class: "stat" }, h("div", { class: "value" }, r.progress.round ? `${r.progress.round} · ${r.progress.phase}` : "–"),
        h("div", { class: "label" }, "round · phase")),
      h("div", { class: "stat" }, h("div", { class: "value" }, h("span", { id: "best-s" }, fmt(r.best ? r.best.s : null)),
        r.best && r.best.s_std !== null ? h("span", { class: "pm", id: "best-s-std" }, " ± " + fmt(r.best.s_std)) : null,
        " ", noiseFlag(r.best)),
        h("div", { class: "label" }, "best S ± std (S_3d " + fmt(r.best ? r.best.s_3d : null) + ")")),
      h("div", { class: "stat" }, h("div", { class: "value" }, fmtInt(u.calls)),
        h("div", { class: "label" }, `LLM calls (${u.cache_hits} cached)`)),
      h("div", { class: "stat" }, h("div", { class: "value", id: "tokens" }, `${fmtInt(u.tokens_in)} / ${fmtInt(u.tokens_out)}`),
        h("div", { class: "label" }, "tokens in / out")),
      h("div", { class: "stat" }, h("div", { class: "value", id: "cost" }, "$" + u.cost_usd.toFixed(4)),
        h("div", { class: "label" }, "LLM cost"))));
  const bestVideo = r.best && r.best.video && r.best.video.ok ? video(r.best.video.video_url, "rollout", "best candidate's episode") : null;
  const best = r.best ? h("div", { id: "best-design" }, bestVideo || image(r.best.url + "/picture", "picture", "best design"),
    h("p", {}, h("a", { href: "#/candidates/" + encodeURIComponent(r.best.candidate_id) }, shortId(r.best.candidate_id, r.id)),
      ` — round ${r.best.round}, S = ${sPm(r.best.s, r.best.s_std)}`, " ", noiseFlag(r.best),
      r.best.s_untrained !== null && r.best.s_untrained !== undefined ?
        h("span", { class: "small muted" }, ` (untrained policy: ${fmt(r.best.s_untrained)})`) : null)) :
    h("p", { class: "muted" }, "no scored candidate yet");
  const chartPanel = h("div", { class: "grid" },
    h("div", { class: "panel" }, h("h2", {}, "Best-so-far S per round"),
      bestChart(r.best_per_round.map((b) => ({ x: b.round, y: b.best_so_far })))),
    h("div", { class: "panel" }, h("h2", {}, bestVideo ? "Best candidate in motion" : "Best design"), best));
  const analysis = h("div", {},
    h("div", { class: "panel" }, h("h2", {}, "History: every candidate's S"), historyChart(arch.data, winners),
      h("p", { class: "small muted" }, "Dots: S (bars ± std over evaluation episodes; red: within noise of the " +
        "untrained policy); hollow: the untrained policy's S; line: the best S so far.")),
    h("div", { class: "grid" },
      h("div", { class: "panel" }, h("h2", {}, "Parallel coordinates"), parallelChart(arch.data)),
      h("div", { class: "panel" }, h("h2", {}, "Parameter importance for S"), importanceChart(imp.data))));
  const exports = h("span", { class: "actions" },
    h("button", { class: "secondary", id: "export-csv", onclick: () => download(base + "/export.csv", r.id + "-candidates.csv") }, "Export CSV"),
    h("button", { class: "secondary", id: "export-json", onclick: () => download(base + "/export.json", r.id + "-candidates.json") }, "Export JSON"));
  const table = h("div", { class: "panel" }, exports, h("h2", {}, `Candidates (${arch.data.candidates.length})`),
    arch.data.candidates.length ? candidateTable(arch.data, r.id, winners) :
      h("p", { class: "muted" }, "No candidate yet: the debate comes first."));
  const tabs = h("div", { class: "tabs" }, rounds.map((k) => h("button", {
    class: k === state.round ? "active" : "", dataset: { round: k },
    onclick: () => { state.round = k; state.roundPinned = k !== rounds[rounds.length - 1]; tick(true); },
  }, `Round ${k}`)));
  const transcript = h("div", { class: "panel" }, h("h2", {}, "Debate transcript"),
    rounds.length ? [tabs, tr.data ? transcriptView(tr.data, r.id) : null] : h("p", { class: "muted" },
      r.state === "running" ? "Round 1 is starting: the agents' first answers appear here." : "The run has not started yet."));
  const training = r.state === "running" ? trainingProgressPanel(r.training_progress) : null;
  show(...[h("p", {}, h("a", { href: "#/" }, "← all runs")), header, training, chartPanel, analysis, table, transcript]
    .filter(Boolean));
  return true;
}

// ---- #/candidates/<id> -----------------------------------------------------------------------------
// The training curve in S (the score that ranks candidates), or in evaluation reward where S was not recorded
// (brax's own evaluator); the first point is the untrained policy.
function curveChart(curve) {
  const W = 560, H = 220;
  const useS = curve.length > 0 && curve.every((p) => p.s !== null && p.s !== undefined);
  const y = (p) => (useS ? p.s : p.eval_reward);
  if (!curve.length) {
    return svg("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, id: "curve-chart" },
      svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no training curve"));
  }
  const xs = curve.map((p) => p.steps), ys = curve.map(y);
  const f = frame("curve-chart", "training curve", W, H, Math.min(...xs), Math.max(...xs, Math.min(...xs) + 1),
    Math.min(...ys), Math.max(...ys), "environment steps", useS ? "S" : "eval reward",
    [{ x: Math.min(...xs), label: fmtInt(Math.min(...xs)) }, { x: Math.max(...xs), label: fmtInt(Math.max(...xs)) }]);
  f.chart.dataset.series = useS ? "s" : "eval_reward";
  f.chart.append(svg("polyline", { class: "series", points: curve.map((p) => `${f.X(p.steps)},${f.Y(y(p))}`).join(" ") }));
  for (const p of curve) f.chart.append(svg("circle", { class: "dot", cx: f.X(p.steps), cy: f.Y(y(p)), r: 3 },
    svg("title", {}, `${p.steps} steps: ` + (p.s !== null ? `S ${p.s.toFixed(1)}, ` : "") + `reward ${p.eval_reward.toFixed(2)}` +
      (p.steps === 0 ? " (untrained policy)" : ""))));
  return f.chart;
}
// S on the nominal model and under each perturbed model (the candidate's robustness evaluation), as bars.
function robustnessPanel(c) {
  const r = c.robustness;
  if (!r) return null;
  const values = [c.s || 0, ...r.s_perturbed];
  const W = 560, H = 200, L = 62, B = 30, T = 12, top = Math.max(...values, 1e-9);
  const bar = (W - L - 10) / values.length;
  const chart = svg("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, id: "robustness-chart", role: "img",
    "aria-label": "S under each perturbed model" });
  values.forEach((v, i) => {
    const h_ = ((H - T - B) * Math.max(v, 0)) / top;
    chart.append(svg("rect", { class: i === 0 ? "bar nominal" : "bar", x: L + i * bar + 2, y: H - B - h_,
      width: bar - 4, height: h_, fill: i === 0 ? "#444" : "#1f5fa8" },
      svg("title", {}, `${i === 0 ? "nominal" : "perturbed " + (i - 1)}: S = ${v.toFixed(1)}`)));
    chart.append(svg("text", { x: L + (i + 0.5) * bar, y: H - B + 14, "text-anchor": "middle" }, i === 0 ? "nom." : String(i - 1)));
  });
  chart.append(svg("text", { x: L - 6, y: T + 8, "text-anchor": "end" }, top.toPrecision(4)),
    svg("line", { class: "axis", x1: L, x2: W - 8, y1: H - B, y2: H - B }));
  return h("div", { class: "panel", id: "robustness" }, h("h2", {}, "Robustness under perturbed physics"),
    h("div", { class: "stats" },
      h("div", { class: "stat" }, h("div", { class: "value", id: "robust-p10" }, fmt(r.s_p10)), h("div", { class: "label" }, "S_p10")),
      h("div", { class: "stat" }, h("div", { class: "value" }, fmt(r.s_mean)), h("div", { class: "label" }, "S mean (perturbed)")),
      h("div", { class: "stat" }, h("div", { class: "value" }, r.robustness === null ? "–" : r.robustness.toFixed(2)),
        h("div", { class: "label" }, "robustness = S_p10 / S")),
      h("div", { class: "stat" }, h("div", { class: "value" }, r.efficiency.toPrecision(3)), h("div", { class: "label" }, "efficiency (m per unit energy)"))),
    chart);
}
function kv(obj, digits = 4) {
  return h("dl", { class: "kv" }, Object.entries(obj).map(([k, v]) => [h("dt", {}, k),
    h("dd", {}, typeof v === "number" ? Number(v).toPrecision(digits) : String(v))]));
}
async function candidatePage(candidateId, force) {
  const { data: c, changed } = await get("/api/candidates/" + encodeURIComponent(candidateId));
  if (!changed && !force) return false;
  const v = c.validation;
  const check = v.reward.check;
  const validation = h("div", {},
    h("h3", {}, "Design"),
    v.design.valid ? h("p", {}, "valid (", `${v.design.attempts} attempt${v.design.attempts > 1 ? "s" : ""}`, ")") :
      h("ul", {}, v.design.issues.map((i) => h("li", {}, `${i.param} = ${i.value}: ${i.message} [${i.rule}]`))),
    v.design.errors.length ? h("pre", {}, v.design.errors.join("\n")) : null,
    h("h3", {}, "Reward program"),
    v.reward.stock ? h("p", {}, "the task's stock reward") :
      h("p", {}, `${v.reward.first_attempt_ok ? "passed at the first attempt" : "repaired"} (${v.reward.attempts} attempt${v.reward.attempts > 1 ? "s" : ""})`),
    check ? h("p", { id: "reward-check" }, h("b", {}, check.ok ? "passed" : "rejected"), ` at stage ${check.stage} (${check.kind}): ${check.message}`) : null,
    v.reward.errors.length ? h("details", { dataset: { key: "reward-errors" } }, h("summary", {}, "reports of the failed attempts"),
      h("pre", {}, v.reward.errors.join("\n\n"))) : null);
  const files = c.artifacts.length ? h("ul", { id: "artifacts" }, c.artifacts.map((a) => h("li", {},
    h("a", { href: "#", onclick: (e) => { e.preventDefault(); download(a.url, a.name); } }, a.name),
    h("span", { class: "small muted" }, ` ${a.kind}, ${fmtInt(a.size_bytes)} bytes`)))) :
    h("p", { class: "muted" }, "no files yet");
  const metrics = Object.fromEntries(Object.entries(c.metrics).filter(([k]) => !k.startsWith("reward_") &&
    !k.startsWith("robust_")));
  const rewardTerms = Object.fromEntries(Object.entries(c.metrics).filter(([k]) => k.startsWith("reward_")));
  show(
    h("p", {}, h("a", { href: "#/runs/" + encodeURIComponent(c.run_id) }, "← run " + c.run_id)),
    h("div", { class: "panel" }, h("h1", { class: "mono", id: "candidate-id" }, c.id, " ", badge(c.state)),
      h("div", { class: "muted" }, `${c.task} · round ${c.round} · design ${c.design_index} · reward ${c.reward_index}`),
      c.error ? h("div", { class: "error-box" }, c.error) : null,
      h("div", { class: "stats" },
        h("div", { class: "stat" }, h("div", { class: "value" }, h("span", { id: "candidate-s" }, fmt(c.s)),
          c.s_std !== null && c.s_std !== undefined ? h("span", { class: "pm", id: "candidate-s-std" }, " ± " + fmt(c.s_std)) : null,
          " ", noiseFlag(c)), h("div", { class: "label" }, "S ± std over evaluation episodes")),
        h("div", { class: "stat" }, h("div", { class: "value", id: "candidate-s-untrained" }, fmt(c.s_untrained)),
          h("div", { class: "label" }, "S of the untrained policy")),
        h("div", { class: "stat" }, h("div", { class: "value" }, fmt(c.s_3d)), h("div", { class: "label" }, "S_3d")),
        h("div", { class: "stat" }, h("div", { class: "value" }, c.attempts), h("div", { class: "label" }, "training attempts")))),
    h("div", { class: "panel", id: "video-panel" }, h("h2", {}, "Evaluation episode"), videoBlock(c.video, "episode of " + c.id)),
    h("div", { class: "grid" },
      h("div", { class: "panel" }, h("h2", {}, "Design"), image(c.picture_url, "picture", "design of " + c.id),
        h("h3", {}, "Parameters"), kv(c.design), h("h3", {}, "Rationale"), h("p", { class: "small" }, c.rationale || "–"),
        c.critique ? [h("h3", {}, "Control agent's critique"), h("p", { class: "small" }, c.critique)] : null),
      h("div", { class: "panel" }, h("h2", {}, "Training"), curveChart(c.curve),
        h("h3", {}, "Metrics"), Object.keys(metrics).length ? kv(metrics) : h("p", { class: "muted" }, "none yet"),
        Object.keys(rewardTerms).length ? [h("h3", {}, "Reward terms"), kv(rewardTerms)] : null,
        h("h3", {}, "Files"), files)),
    ...(c.robustness ? [robustnessPanel(c)] : []),
    h("div", { class: "grid" },
      h("div", { class: "panel" }, h("h2", {}, "Reward code"), h("pre", { id: "reward-code" }, c.reward_code)),
      h("div", { class: "panel" }, h("h2", {}, "Validation report"), validation)),
    h("div", { class: "panel" }, h("details", { dataset: { key: "xml" } }, h("summary", {}, "MuJoCo XML"),
      h("pre", { id: "design-xml" }, c.xml))));
  return true;
}

// ---- start -------------------------------------------------------------------------------------------
document.getElementById("token-button").addEventListener("click", () => {
  clearTimeout(pollTimer);
  state.route = { name: "token" };
  show(tokenForm(token() ? "A token is set for this tab; enter another to replace it." : "Enter the service's token."));
});
window.addEventListener("hashchange", route);
route();
