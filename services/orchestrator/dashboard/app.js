/* Debate2Create dashboard: plain JavaScript, no dependencies, no network beyond this service's API.
 *
 * Views (hash routes): #/ runs list and new-run form; #/runs/<id> a run; #/candidates/<id> a candidate.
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
  specSchema: null };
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
const shortId = (id, runId) => (runId && id.startsWith(runId + "-") ? id.slice(runId.length + 1) : id);
const badge = (s) => h("span", { class: "badge " + s, "data-state": s }, s);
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
  root.replaceChildren(...nodes);
  keepOpen(root);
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
    else await candidatePage(page.id, force);
    setConnection(true, "live · " + new Date().toLocaleTimeString("en-GB", { hour12: false }));
  } catch (err) {
    if (err instanceof TypeError) setConnection(false, "service unreachable, retrying…");
    else showError(err);
  }
  if (state.route === page) pollTimer = setTimeout(() => tick(false), POLL_MS);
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
  const rows = page.items.map((r) => h("tr", { class: "clickable", dataset: { run: r.id },
      onclick: () => (location.hash = "#/runs/" + encodeURIComponent(r.id)) },
    h("td", { class: "mono" }, h("a", { href: "#/runs/" + encodeURIComponent(r.id) }, r.id)),
    h("td", {}, badge(r.state)),
    h("td", {}, r.task), h("td", {}, r.method),
    h("td", {}, `${r.rounds} × ${r.designs} × ${r.rewards}`), h("td", {}, r.budget), h("td", { class: "mono" }, r.llm),
    h("td", {}, progressBar(r.progress.fraction),
      h("span", { class: "small muted" }, `${r.progress.candidates_done}/${r.progress.candidate_budget}` +
        (r.progress.phase ? ` · r${r.progress.round} ${r.progress.phase}` : ""))),
    h("td", { class: "num" }, fmt(r.best_s)), h("td", { class: "small" }, when(r.created_at))));
  show(
    h("div", { class: "panel" }, h("h2", {}, "New run"), newRunForm(schema)),
    h("div", { class: "panel" }, h("h2", {}, `Runs (${page.total})`),
      page.items.length === 0 ? h("p", { class: "muted" }, "No runs yet.") :
        h("table", { id: "runs-table" }, h("thead", {}, h("tr", {},
          ["run", "state", "task", "method", "rounds × designs × rewards", "budget", "LLM", "progress", "best S",
            "created"].map((t) => h("th", { class: t === "best S" ? "num" : "" }, t)))),
        h("tbody", {}, rows))));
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
  const rows = sortCandidates(archive.candidates).map((c) => h("tr", {
      class: "clickable" + (winners.has(c.id) ? " winner" : ""), dataset: { candidate: c.id, state: c.state },
      onclick: () => (location.hash = "#/candidates/" + encodeURIComponent(c.id)) },
    h("td", {}, c.state === "succeeded" || c.state === "failed" || c.state === "training" || c.state === "pending" ?
      image(c.picture_url, "thumb", "design of " + c.id) : null),
    h("td", { class: "mono" }, h("a", { href: "#/candidates/" + encodeURIComponent(c.id) }, shortId(c.id, runId)),
      winners.has(c.id) ? h("span", { class: "small muted", title: "round winner" }, " ★") : null,
      front.has(c.id) ? h("span", { class: "small muted pareto", title: "on the Pareto front (S, robustness, efficiency)" }, " ◆") : null),
    h("td", { class: "num" }, c.round),
    h("td", {}, badge(c.state), c.error ? h("div", { class: "small muted" }, c.error.slice(0, 90)) : null),
    h("td", { class: "num" }, fmt(c.s)), h("td", { class: "num" }, fmt(c.s_3d)),
    h("td", { class: "num" }, fmt(c.robustness ? c.robustness.s_p10 : null)),
    h("td", { class: "num" }, c.robustness && c.robustness.robustness !== null ? c.robustness.robustness.toFixed(2) : "–"),
    h("td", { class: "params mono" }, paramsText(c.params, archive.parameter_names)),
    h("td", { class: "reward" }, c.reward_summary)));
  return h("table", { id: "candidates-table" }, h("thead", {}, head), h("tbody", {}, rows));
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
  const r = run.data;
  const rounds = r.best_per_round.map((b) => b.round);
  // Follow the newest round until the user picks one.
  if (!state.roundPinned || !rounds.includes(state.round)) state.round = rounds.length ? rounds[rounds.length - 1] : null;
  const tr = state.round !== null ? await get(`${base}/rounds/${state.round}`) : { data: null, changed: false };
  if (!force && !run.changed && !arch.changed && !tr.changed) return false;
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
    h("div", { class: "muted" }, `${r.method} on ${r.task} · ${r.rounds} rounds × ${r.designs} designs × ${r.rewards} rewards · budget ${r.budget} · LLM ${r.llm} · seed ${r.seed}`),
    r.error ? h("div", { class: "error-box", id: "run-error" }, r.error) : null,
    h("div", { class: "stats" },
      h("div", { class: "stat" }, h("div", { class: "value", id: "run-progress" }, `${r.progress.candidates_done}/${r.progress.candidate_budget}`),
        h("div", { class: "label" }, "candidates trained" + (r.progress.candidates_failed ? ` (${r.progress.candidates_failed} failed)` : "")),
        progressBar(r.progress.fraction)),
      h("div", { class: "stat" }, h("div", { class: "value" }, r.progress.round ? `${r.progress.round} · ${r.progress.phase}` : "–"),
        h("div", { class: "label" }, "round · phase")),
      h("div", { class: "stat" }, h("div", { class: "value", id: "best-s" }, fmt(r.best ? r.best.s : null)),
        h("div", { class: "label" }, "best S (S_3d " + fmt(r.best ? r.best.s_3d : null) + ")")),
      h("div", { class: "stat" }, h("div", { class: "value" }, fmtInt(u.calls)),
        h("div", { class: "label" }, `LLM calls (${u.cache_hits} cached)`)),
      h("div", { class: "stat" }, h("div", { class: "value", id: "tokens" }, `${fmtInt(u.tokens_in)} / ${fmtInt(u.tokens_out)}`),
        h("div", { class: "label" }, "tokens in / out")),
      h("div", { class: "stat" }, h("div", { class: "value", id: "cost" }, "$" + u.cost_usd.toFixed(4)),
        h("div", { class: "label" }, "LLM cost"))));
  const best = r.best ? h("div", {}, image(r.best.url + "/picture", "picture", "best design"),
    h("p", {}, h("a", { href: "#/candidates/" + encodeURIComponent(r.best.candidate_id) }, shortId(r.best.candidate_id, r.id)),
      ` — round ${r.best.round}, S = ${fmt(r.best.s)}`)) : h("p", { class: "muted" }, "no scored candidate yet");
  const chartPanel = h("div", { class: "grid" },
    h("div", { class: "panel" }, h("h2", {}, "Best-so-far S per round"),
      bestChart(r.best_per_round.map((b) => ({ x: b.round, y: b.best_so_far })))),
    h("div", { class: "panel" }, h("h2", {}, "Best design"), best));
  const table = h("div", { class: "panel" }, h("h2", {}, `Candidates (${arch.data.candidates.length})`),
    arch.data.candidates.length ? candidateTable(arch.data, r.id, winners) :
      h("p", { class: "muted" }, "No candidate yet: the debate comes first."));
  const tabs = h("div", { class: "tabs" }, rounds.map((k) => h("button", {
    class: k === state.round ? "active" : "", dataset: { round: k },
    onclick: () => { state.round = k; state.roundPinned = k !== rounds[rounds.length - 1]; tick(true); },
  }, `Round ${k}`)));
  const transcript = h("div", { class: "panel" }, h("h2", {}, "Debate transcript"),
    rounds.length ? [tabs, tr.data ? transcriptView(tr.data, r.id) : null] : h("p", { class: "muted" }, "The run has not started yet."));
  show(h("p", {}, h("a", { href: "#/" }, "← all runs")), header, chartPanel, table, transcript);
  return true;
}

// ---- #/candidates/<id> -----------------------------------------------------------------------------
function curveChart(curve) {
  const W = 560, H = 220, L = 62, R = 16, T = 14, B = 34;
  const chart = svg("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, id: "curve-chart", role: "img",
    "aria-label": "training curve" });
  if (!curve.length) {
    chart.append(svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no training curve"));
    return chart;
  }
  const xs = curve.map((p) => p.steps), ys = curve.map((p) => p.eval_reward);
  const x0 = Math.min(...xs), x1 = Math.max(...xs, x0 + 1);
  let y0 = Math.min(...ys), y1 = Math.max(...ys);
  if (y1 - y0 < 1e-9) { y0 -= 1; y1 += 1; }
  const X = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const Y = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  for (let i = 0; i <= 4; i++) {
    const v = y0 + ((y1 - y0) * i) / 4;
    chart.append(svg("line", { class: "grid-line", x1: L, x2: W - R, y1: Y(v), y2: Y(v) }),
      svg("text", { x: L - 6, y: Y(v) + 4, "text-anchor": "end" }, v.toPrecision(4)));
  }
  chart.append(svg("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }),
    svg("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }),
    svg("text", { x: L, y: H - B + 16 }, fmtInt(x0)), svg("text", { x: W - R, y: H - B + 16, "text-anchor": "end" }, fmtInt(x1)),
    svg("text", { x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle" }, "environment steps"),
    svg("text", { x: 12, y: (T + H - B) / 2, transform: `rotate(-90 12 ${(T + H - B) / 2})`, "text-anchor": "middle" },
      "eval reward"),
    svg("polyline", { class: "series", points: curve.map((p) => `${X(p.steps)},${Y(p.eval_reward)}`).join(" ") }));
  for (const p of curve) chart.append(svg("circle", { class: "dot", cx: X(p.steps), cy: Y(p.eval_reward), r: 3 },
    svg("title", {}, `${p.steps} steps: reward ${p.eval_reward.toFixed(2)}` + (p.s !== null ? `, S ${p.s.toFixed(1)}` : ""))));
  return chart;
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
        h("div", { class: "stat" }, h("div", { class: "value", id: "candidate-s" }, fmt(c.s)), h("div", { class: "label" }, "S")),
        h("div", { class: "stat" }, h("div", { class: "value" }, fmt(c.s_3d)), h("div", { class: "label" }, "S_3d")),
        h("div", { class: "stat" }, h("div", { class: "value" }, c.attempts), h("div", { class: "label" }, "training attempts")))),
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
