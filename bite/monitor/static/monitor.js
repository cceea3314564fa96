// bite monitor: draws the snapshots the server pushes over /ws. No libraries, no network beyond
// this server. Text from the mission is always set with textContent, never parsed as HTML.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const FALLBACK_COLORS = ["#d1495b", "#2e86ab", "#e0a100", "#3d9a50", "#8e44ad", "#e67e22"];
let last = null;
let graphReady = false;
let only = null; // the robot whose stack alone is highlighted (null: every robot)
const cards = new Map(); // decision instance -> {el, key}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function colorOf(robot, index) {
  return robot.color || FALLBACK_COLORS[index % FALLBACK_COLORS.length];
}

function rel(t) {
  if (!last || last.t0 == null || t == null) return "";
  return "+" + (t - last.t0).toFixed(3) + " s";
}

async function loadGraph() {
  const box = document.getElementById("graph");
  try {
    const r = await fetch("graph.svg");
    if (!r.ok) {
      box.textContent = await r.text();
      box.classList.add("empty");
      return;
    }
    box.innerHTML = await r.text(); // our own server's SVG, generated from the spec
    graphReady = true;
    if (last) drawGraph(last);
  } catch (err) {
    box.textContent = "the graph could not be loaded: " + err;
  }
}

function connect() {
  const status = document.getElementById("connection");
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { status.textContent = "live"; status.className = "conn conn-live"; };
  ws.onmessage = (e) => { last = JSON.parse(e.data); draw(last); };
  ws.onclose = () => {
    if (last && last.ended) return;
    status.textContent = "reconnecting";
    status.className = "conn conn-lost";
    setTimeout(connect, 1000);
  };
}

function draw(s) {
  document.getElementById("mission").textContent = s.mission;
  document.getElementById("configuration").textContent = "configuration " + (s.configuration || "as written");
  document.getElementById("clock").textContent = s.last && s.t0 ? ((s.last - s.t0).toFixed(1) + " s") : "";
  const t = s.totals;
  document.getElementById("totals").textContent =
    `${t.messages} protocol messages · ${t.informs} informs · ${t.decisions} decision records`;
  if (s.ended) {
    const status = document.getElementById("connection");
    status.textContent = "ended";
    status.className = "conn conn-ended";
  }
  drawFilter(s);
  drawGraph(s);
  drawRobots(s);
  drawWorld(s);
  drawDecisions(s);
  drawList("timeline", s.timeline, (e) => [e.robot, e.kind, e.text]);
  drawList("membership", s.membership, (e) => [e.robot, e.kind, e.kind === "joined" ? "token up" : "token gone"]);
}

function drawFilter(s) {
  const box = document.getElementById("robot-filter");
  const want = ["all", ...s.robots.map((r) => r.id)].join(",");
  if (box.dataset.robots !== want) {
    box.dataset.robots = want;
    box.replaceChildren();
    const all = el("button", { "data-robot": "", text: "every robot" });
    box.append(all);
    s.robots.forEach((r, i) => {
      const b = el("button", { "data-robot": r.id }, el("span", { class: "swatch", style: `background:${colorOf(r, i)}` }), r.id);
      box.append(b);
    });
    box.onclick = (e) => {
      const b = e.target.closest("button");
      if (!b) return;
      only = b.dataset.robot || null;
      if (last) draw(last);
    };
  }
  for (const b of box.querySelectorAll("button")) b.classList.toggle("on", (b.dataset.robot || null) === only);
}

function drawGraph(s) {
  if (!graphReady) return;
  const svg = document.querySelector("#graph svg");
  for (const g of svg.querySelectorAll(".behavior.active, .behavior.current")) g.classList.remove("active", "current");
  for (const b of svg.querySelectorAll(".badge")) b.remove();
  const onBox = new Map();
  s.robots.forEach((r, i) => {
    if (only && r.id !== only) return;
    r.stack.forEach((name, depth) => {
      const g = document.getElementById("b-" + name.replace(/[^A-Za-z0-9_-]/g, "_"));
      if (!g) return;
      g.classList.add("active");
      if (depth === r.stack.length - 1) g.classList.add("current");
      const n = onBox.get(g) || 0;
      onBox.set(g, n + 1);
      const rect = g.querySelector("rect.box");
      const x = parseFloat(rect.getAttribute("x")) + parseFloat(rect.getAttribute("width")) - 13 - 22 * n;
      const y = parseFloat(rect.getAttribute("y")) + 12;
      const badge = document.createElementNS(SVG_NS, "g");
      badge.setAttribute("class", "badge");
      badge.setAttribute("data-robot", r.id);
      const c = document.createElementNS(SVG_NS, "circle");
      c.setAttribute("cx", x); c.setAttribute("cy", y); c.setAttribute("r", 9);
      c.setAttribute("fill", colorOf(r, i)); c.setAttribute("stroke", "#1d2733");
      const t = document.createElementNS(SVG_NS, "text");
      t.setAttribute("x", x); t.setAttribute("y", y + 4); t.setAttribute("text-anchor", "middle");
      t.setAttribute("style", "font-size:11px;font-weight:bold;fill:#fff;stroke:#1d2733;stroke-width:2.5px;paint-order:stroke");
      t.textContent = r.id;
      badge.append(c, t);
      g.append(badge);
    });
  });
}

function drawRobots(s) {
  const body = document.querySelector("#robots tbody");
  body.replaceChildren(...s.robots.map((r, i) => {
    const pose = r.pose.length === 3
      ? `${r.pose[0].toFixed(0)}, ${r.pose[1].toFixed(0)}, ${(r.pose[2] * 180 / Math.PI).toFixed(0)}°` : "";
    // a token that goes away after the mission ended is a robot leaving; before, a robot lost
    const member = r.alive === null ? "?" : r.alive ? "joined" : (r.status === "done" ? "left" : "lost");
    return el("tr", { "data-robot": r.id },
      el("td", {}, el("span", { class: "swatch", style: `background:${colorOf(r, i)}` }), r.id),
      el("td", { class: "member", text: member }),
      el("td", { class: "status status-" + r.status, text: r.status + (r.error ? ": " + r.error : "") }),
      el("td", { class: "stack", text: r.stack.join(" › ") }),
      el("td", { class: "interaction", text: r.interaction }),
      el("td", { class: "pose", text: pose }),
      el("td", { class: "sent", text: String(r.sent) }));
  }));
}

function drawWorld(s) {
  const cv = document.getElementById("world");
  const ctx = cv.getContext("2d");
  const W = cv.width, H = cv.height;
  ctx.clearRect(0, 0, W, H);
  const pts = [];
  for (const r of s.robots) {
    for (const p of r.path) pts.push(p);
    if (r.pose.length === 3) pts.push(r.pose);
  }
  if (!pts.length) {
    ctx.fillStyle = "#5c6773";
    ctx.fillText("no pose yet", 12, 20);
    return;
  }
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const p of pts) { x0 = Math.min(x0, p[0]); x1 = Math.max(x1, p[0]); y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]); }
  const m = 500;
  x0 -= m; x1 += m; y0 -= m; y1 += m;
  const k = Math.min(W / (x1 - x0), H / (y1 - y0));
  const ox = (W - (x1 - x0) * k) / 2, oy = (H - (y1 - y0) * k) / 2;
  const X = (x) => ox + (x - x0) * k;
  const Y = (y) => H - oy - (y - y0) * k; // y up, as on the floor
  ctx.strokeStyle = "#e3e8ee"; ctx.lineWidth = 1; ctx.fillStyle = "#8a97a8"; ctx.font = "10px sans-serif";
  for (let g = Math.ceil(x0 / 1000) * 1000; g <= x1; g += 1000) {
    ctx.beginPath(); ctx.moveTo(X(g), 0); ctx.lineTo(X(g), H); ctx.stroke(); ctx.fillText((g / 1000) + " m", X(g) + 2, H - 4);
  }
  for (let g = Math.ceil(y0 / 1000) * 1000; g <= y1; g += 1000) {
    ctx.beginPath(); ctx.moveTo(0, Y(g)); ctx.lineTo(W, Y(g)); ctx.stroke();
  }
  s.robots.forEach((r, i) => {
    const color = colorOf(r, i);
    if (r.path.length > 1) {
      ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.beginPath();
      r.path.forEach((p, j) => (j ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
      ctx.stroke();
    }
    if (r.pose.length === 3) {
      const [x, y, h] = r.pose;
      const size = 11;
      ctx.save();
      ctx.translate(X(x), Y(y));
      ctx.rotate(-h); // canvas y points down
      ctx.beginPath(); ctx.moveTo(size, 0); ctx.lineTo(-size * 0.7, size * 0.6); ctx.lineTo(-size * 0.7, -size * 0.6); ctx.closePath();
      ctx.fillStyle = color; ctx.strokeStyle = "#1d2733"; ctx.lineWidth = 1.2; ctx.fill(); ctx.stroke();
      ctx.restore();
      ctx.fillStyle = "#1d2733"; ctx.font = "bold 12px sans-serif";
      ctx.fillText(r.id, X(x) + 10, Y(y) - 10);
    }
  });
}

function verdict(d) {
  if (!d.finished) return ["running", "running"];
  if (d.agreed) return ["agreed", d.fallback ? "agreed (fallback)" : "agreed"];
  return ["disagreed", "disagreed"];
}

function card(d) {
  const [cls, word] = verdict(d);
  const results = el("table", { class: "results" },
    el("tr", {}, el("th", { text: "member" }), el("th", { text: "committed" }), el("th", { text: "outcome" }), el("th", { text: "ms" })));
  for (const m of d.members.length ? d.members : Object.keys(d.results)) {
    const r = d.results[m];
    results.append(el("tr", { "data-member": m },
      el("td", { text: m }), el("td", { class: "result", text: r ? r.result : "…" }),
      el("td", { text: r ? r.outcome : "" }), el("td", { text: r ? r.ms.toFixed(1) : "" })));
  }
  const msgs = el("table", { class: "messages" },
    el("tr", {}, el("th", { text: "when" }), el("th", { text: "from" }), el("th", { text: "message" }), el("th", { text: "content" })));
  for (const m of d.messages) {
    msgs.append(el("tr", {}, el("td", { text: rel(m.t) }), el("td", { text: m.from }),
      el("td", { text: m.type }), el("td", { class: "body", text: m.body })));
  }
  const more = d.total_messages > d.messages.length ? ` (last ${d.messages.length} shown)` : "";
  const details = el("details", {}, el("summary", { text: `${d.total_messages} messages exchanged${more}` }), msgs);
  return el("div", { class: `decision ${d.finished ? "finished" : "running"} ${cls}`, "data-instance": d.instance },
    el("div", { class: "head" },
      el("span", { class: "instance", text: d.instance }),
      el("span", { class: "what", text: `${d.kind || "?"} at ${d.point || "?"}` }),
      el("span", { class: "protocol", text: d.protocol || "?" }),
      el("span", { class: "members", text: `${d.subteam} {${d.members.join(", ")}}` }),
      el("span", { class: "t", text: rel(d.started) }),
      el("span", { class: "agreement", text: word })),
    results, details);
}

function drawDecisions(s) {
  const box = document.getElementById("decisions");
  if (!s.decisions.length) {
    box.replaceChildren(el("p", { class: "empty", text: "no decision yet" }));
    cards.clear();
    return;
  }
  const order = [];
  for (const d of s.decisions.slice().reverse()) { // the newest on top
    const key = `${d.total_messages}/${Object.keys(d.results).length}/${d.protocol}/${d.members.length}`;
    let c = cards.get(d.instance);
    if (!c || c.key !== key) {
      const open = c ? c.el.querySelector("details").open : false;
      const fresh = card(d);
      fresh.querySelector("details").open = open;
      c = { el: fresh, key };
      cards.set(d.instance, c);
    }
    order.push(c.el);
  }
  box.replaceChildren(...order);
}

function drawList(id, items, parts) {
  const list = document.getElementById(id);
  const shown = items.slice(-300).reverse();
  list.replaceChildren(...shown.map((e) => {
    const [robot, kind, text] = parts(e);
    return el("li", { class: "k-" + kind },
      el("span", { class: "t", text: rel(e.t) }), el("span", { class: "k k-" + kind, text: `${robot} ${kind}` }), text);
  }));
  if (!items.length) list.replaceChildren(el("li", { class: "empty", text: "nothing yet" }));
}

loadGraph();
connect();
