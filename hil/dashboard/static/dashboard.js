/* swing-hil dashboard, the page side (plain JavaScript, no build step; uPlot draws the charts).
 *
 * The server (hil/dashboard/server.py) sends min/max-decimated points per pixel column, the
 * state changes, the event markers, the counters and the status document of every machine
 * over one WebSocket; this file keeps the last window of each machine, draws the active
 * machine's charts at the display rate, and sends back its plot width ("view") and the
 * replay controls. Everything the tests read is on `window.dash`.
 */
"use strict";
(function () {
  const STATE_COLORS = { INIT: "#9e9e9e", ACTIVE: "#2e7d32", SAFE: "#f9a825", FAULT: "#c62828" };
  const KIND_COLORS = {
    start: "#1565c0", stop: "#1565c0", gains: "#6a1b9a", reject: "#6d4c41", gap: "#616161",
    restart: "#000000", fault: "#c62828",
  };
  const PALETTE = ["#1565c0", "#e53935", "#2e7d32", "#fb8c00", "#8e24aa", "#00897b"];
  const Y_AXIS_PX = 64;     // fixed axis widths keep every chart's plot area aligned
  const Y2_AXIS_PX = 48;
  const CHART_PX = 130;     // plot height of one strip chart [CSS px]
  const BAND_PX = 72;       // plot height of the state band (26 px) and the event lane

  const dash = {
    init: null, connected: false, paused: false, zoom: null, active: null, machines: {},
    source: {}, messages: 0, ws: null, columns: 0,
  };
  window.dash = dash;

  const $ = (sel) => document.querySelector(sel);
  const el = (tag, attrs, ...kids) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v; else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v);
    }
    for (const kid of kids) e.append(kid);
    return e;
  };

  function fmt(v, digits) {
    if (v === null || v === undefined || (typeof v === "number" && !isFinite(v))) return "—";
    if (typeof v !== "number") return typeof v === "object" ? JSON.stringify(v) : String(v);
    if (Number.isInteger(v)) return String(v);
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(digits || 3);
    return v.toPrecision(digits || 4);
  }

  function seriesMeta(name) {
    return dash.init.series.find((s) => s.name === name) || { name, label: name, unit: "" };
  }

  function markerColor(mk) {
    if (mk.kind === "state") return STATE_COLORS[mk.new] || "#424242";
    return KIND_COLORS[mk.kind] || "#424242";
  }

  // -- machines ---------------------------------------------------------------------------

  function machine(id) {
    let m = dash.machines[id];
    if (m) return m;
    m = {
      id, x: [], y: {}, states: [], markers: new Map(), counters: {}, status: null,
      statusError: null, charts: [], band: null, built: false, dirty: true, frozen: null,
    };
    for (const s of dash.init.series) m.y[s.name] = [];
    const section = $("#machine-template").content.firstElementChild.cloneNode(true);
    section.dataset.machine = id;
    $("#machines").append(section);
    m.section = section;
    const dot = el("span", { class: "dot" });
    const tab = el("button", { type: "button", role: "tab", "aria-selected": "false" }, dot, id);
    tab.dataset.machine = id;
    tab.addEventListener("click", () => activate(id));
    $("#tabs").append(tab);
    m.tab = tab;
    m.tabDot = dot;
    dash.machines[id] = m;
    if (dash.source.mode === "replay") renderStatus(m);
    if (!dash.active) activate(id);
    updateNotice();
    return m;
  }

  function activate(id) {
    dash.active = id;
    dash.zoom = null;
    for (const m of Object.values(dash.machines)) {
      const on = m.id === id;
      m.section.hidden = !on;
      m.tab.setAttribute("aria-selected", on ? "true" : "false");
    }
    const m = dash.machines[id];
    if (!m.built) build(m);
    resize();
    m.dirty = true;
    render();
  }

  // -- charts -----------------------------------------------------------------------------

  function markersPlugin(m) {
    return {
      hooks: {
        draw: (u) => {
          const ctx = u.ctx;
          const { left, top, width, height } = u.bbox;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, height);
          ctx.clip();
          ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
          ctx.lineWidth = devicePixelRatio;
          for (const mk of m.markers.values()) {
            const px = u.valToPos(mk.x, "x", true);
            if (px < left || px > left + width) continue;
            ctx.strokeStyle = markerColor(mk);
            ctx.beginPath();
            ctx.moveTo(px, top);
            ctx.lineTo(px, top + height);
            ctx.stroke();
          }
          ctx.restore();
        },
      },
    };
  }

  function bandPlugin(m) {
    return {
      hooks: {
        draw: (u) => {
          const ctx = u.ctx;
          const dpr = devicePixelRatio;
          const { left, top, width, height } = u.bbox;
          const src = dash.paused && m.frozen ? m.frozen : m;
          const lastX = src.x.length ? src.x[src.x.length - 1] : null;
          const bandH = 26 * dpr;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, height);
          ctx.clip();
          ctx.fillStyle = "#eeeeee";
          ctx.fillRect(left, top, width, bandH);
          ctx.font = `${11 * dpr}px sans-serif`;
          ctx.textBaseline = "middle";
          const st = src.states;
          for (let i = 0; i < st.length && lastX !== null; i++) {
            const x0 = st[i][0];
            const x1 = i + 1 < st.length ? st[i + 1][0] : lastX;
            const p0 = Math.max(u.valToPos(x0, "x", true), left);
            const p1 = Math.min(u.valToPos(x1, "x", true), left + width);
            if (p1 <= p0) continue;
            ctx.fillStyle = STATE_COLORS[st[i][1]] || "#424242";
            ctx.fillRect(p0, top, Math.max(p1 - p0, dpr), bandH);
            if (p1 - p0 > 60 * dpr) {
              ctx.fillStyle = st[i][1] === "SAFE" ? "#212121" : "#ffffff";
              ctx.fillText(st[i][1], p0 + 6 * dpr, top + bandH / 2);
            }
          }
          // event lane: a line through the band, a triangle and the label (two label rows)
          const rowEnd = [-Infinity, -Infinity];
          const sorted = [...m.markers.values()].sort((a, b) => a.x - b.x);
          for (const mk of sorted) {
            const px = u.valToPos(mk.x, "x", true);
            if (px < left - 1 || px > left + width + 1) continue;
            const color = markerColor(mk);
            ctx.fillStyle = color;
            ctx.strokeStyle = color;
            ctx.lineWidth = 2 * dpr;
            ctx.beginPath();
            ctx.moveTo(px, top);
            ctx.lineTo(px, top + bandH);
            ctx.stroke();
            const ty = top + bandH + 2 * dpr;
            ctx.beginPath();
            ctx.moveTo(px, ty);
            ctx.lineTo(px - 5 * dpr, ty + 8 * dpr);
            ctx.lineTo(px + 5 * dpr, ty + 8 * dpr);
            ctx.closePath();
            ctx.fill();
            const label = mk.label.length > 48 ? mk.label.slice(0, 47) + "…" : mk.label;
            const w = ctx.measureText(label).width;
            const lx = Math.max(left, Math.min(px - 2 * dpr, left + width - w - 2 * dpr));
            const row = rowEnd.findIndex((end) => lx > end + 6 * dpr);
            if (row >= 0) {
              ctx.fillStyle = "#212121";
              ctx.fillText(label, lx, ty + (16 + 14 * row) * dpr);
              rowEnd[row] = lx + w;
            }
          }
          ctx.restore();
        },
      },
    };
  }

  function selectPlugin(m) {
    // drag on any chart: pause the view and zoom every chart of the machine to that range
    return {
      hooks: {
        setSelect: (u) => {
          if (u.select.width < 3) return;
          const min = u.posToVal(u.select.left, "x");
          const max = u.posToVal(u.select.left + u.select.width, "x");
          u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
          if (!dash.paused) setPaused(true);
          dash.zoom = { min, max };
          m.dirty = true;
          render(true);
        },
      },
    };
  }

  function makeChart(m, def, width) {
    const series = [{ label: "t [s]", value: (u, v) => (v == null ? "—" : v.toFixed(3)) }];
    let c = 0;
    const names = [...def.left, ...def.right];
    for (const name of names) {
      const meta = seriesMeta(name);
      series.push({
        label: meta.label + (meta.unit && def.right.includes(name) ? ` [${meta.unit}]` : ""),
        stroke: PALETTE[c++ % PALETTE.length], width: 1.25, spanGaps: false,
        scale: def.right.includes(name) ? "y2" : "y", points: { show: false },
        value: (u, v) => fmt(v),
      });
    }
    const hasRight = def.right.length > 0;
    const opts = {
      width, height: CHART_PX + 30, series, legend: { show: true },
      cursor: { sync: { key: "m:" + m.id }, drag: { x: true, y: false, setScale: false } },
      scales: { x: { time: false }, y: { auto: true }, y2: hasRight ? { auto: true } : { range: [0, 1] } },
      axes: [
        { size: 28, values: (u, vals) => vals.map((v) => v.toFixed(1)) },
        { scale: "y", size: Y_AXIS_PX, values: (u, vals) => vals.map((v) => fmt(v, 3)) },
        {
          scale: "y2", side: 1, size: Y2_AXIS_PX, grid: { show: false },
          values: hasRight ? (u, vals) => vals.map((v) => fmt(v, 2)) : () => [],
          stroke: hasRight ? "#000" : "transparent", ticks: { show: hasRight },
        },
      ],
      plugins: [markersPlugin(m), selectPlugin(m)],
    };
    const box = el("div", { class: "chart" });
    box.dataset.chart = def.id;
    const unit = def.unit ? ` [${def.unit}]` : "";
    const title = el("div", { class: "chart-title", text: def.title },
      el("span", { class: "unit", text: unit }));
    m.section.querySelector(".charts").append(title, box);
    const data = [m.x, ...names.map((n) => m.y[n])];
    const u = new uPlot(opts, data, box);
    return { id: def.id, def, names, u, title: def.title + unit };
  }

  function makeBand(m, width) {
    const title = el("div", { class: "band-title", text: "state and events " });
    const legend = el("span", { class: "legend-states" });
    for (const [s, col] of Object.entries(STATE_COLORS)) {
      const i = el("i");
      i.style.background = col;
      legend.append(el("span", {}, i, s));
    }
    title.append(legend);
    const box = el("div", { class: "band" });
    m.section.querySelector(".charts").append(title, box);
    const opts = {
      width, height: BAND_PX + 36, legend: { show: false },
      cursor: { sync: { key: "m:" + m.id }, drag: { x: true, y: false, setScale: false } },
      series: [{}, { scale: "y", show: false }],
      scales: { x: { time: false }, y: { range: [0, 1] } },
      axes: [
        { size: 28, values: (u, vals) => vals.map((v) => v.toFixed(1)) },
        { scale: "y", size: Y_AXIS_PX, values: () => [], grid: { show: false }, ticks: { show: false } },
        { scale: "y", side: 1, size: Y2_AXIS_PX, values: () => [], grid: { show: false }, ticks: { show: false }, stroke: "transparent" },
      ],
      plugins: [bandPlugin(m), selectPlugin(m)],
    };
    const u = new uPlot(opts, [[0, 1], [null, null]], box);
    return { id: "band", u, title: "state and events" };
  }

  function chartWidth(m) {
    return Math.max(300, m.section.querySelector(".charts").clientWidth);
  }

  function build(m) {
    const w = chartWidth(m);
    m.charts = dash.init.charts.map((def) => makeChart(m, def, w));
    m.band = makeBand(m, w);
    m.built = true;
  }

  function resize() {
    const m = dash.machines[dash.active];
    if (!m || !m.built) return;
    const w = chartWidth(m);
    for (const c of [...m.charts, m.band]) c.u.setSize({ width: w, height: c.u.height });
    sendView();
  }

  function plotColumns() {
    const m = dash.machines[dash.active];
    if (m && m.built) return Math.round(m.charts[0].u.bbox.width / devicePixelRatio);
    return Math.round(Math.max(300, window.innerWidth - 340) - Y_AXIS_PX - Y2_AXIS_PX);
  }

  function sendView() {
    const cols = plotColumns();
    if (!dash.ws || dash.ws.readyState !== 1 || Math.abs(cols - dash.columns) < 2) return;
    dash.columns = cols;
    dash.ws.send(JSON.stringify({ type: "view", columns: cols }));
  }

  function viewRange(src) {
    if (dash.zoom) return dash.zoom;
    const W = dash.init.window_s;
    if (!src.x.length) return { min: 0, max: W };
    const first = src.x[0];
    const last = src.x[src.x.length - 1];
    const max = Math.max(last, first + W);
    return { min: max - W, max };
  }

  function render(force) {
    const m = dash.machines[dash.active];
    if (!m || !m.built || (!m.dirty && !force) || (dash.paused && !force)) return;
    m.dirty = false;
    const src = dash.paused && m.frozen ? m.frozen : m;
    const r = viewRange(src);
    dash.view = r;
    for (const c of m.charts) {
      c.u.batch(() => {
        c.u.setData([src.x, ...c.names.map((n) => src.y[n])], false);
        c.u.setScale("x", r);
      });
    }
    m.band.u.batch(() => {
      m.band.u.setData([[r.min, r.max], [null, null]], false);
      m.band.u.setScale("x", r);
    });
  }

  // -- pause and export -------------------------------------------------------------------

  function freeze(m) {
    const y = {};
    for (const k of Object.keys(m.y)) y[k] = m.y[k].slice();
    return { x: m.x.slice(), y, states: m.states.map((s) => s.slice()) };
  }

  function setPaused(on) {
    dash.paused = on;
    if (!on) dash.zoom = null;
    for (const m of Object.values(dash.machines)) m.frozen = on ? freeze(m) : null;
    const b = $("#pause");
    b.textContent = on ? "Resume view" : "Pause view";
    b.setAttribute("aria-pressed", on ? "true" : "false");
    const m = dash.machines[dash.active];
    if (m) m.dirty = true;
    render(true);
  }

  function download(href, name) {
    const a = el("a", { href, download: name });
    document.body.append(a);
    a.click();
    a.remove();
  }

  function exportCsv() {
    const m = dash.machines[dash.active];
    if (!m) return;
    const r = dash.view || viewRange(m);
    const q = `machine=${encodeURIComponent(m.id)}&x0=${r.min}&x1=${r.max}`;
    download(`api/export.csv?${q}`, "");
  }

  function exportPng() {
    const m = dash.machines[dash.active];
    if (!m || !m.built) return null;
    const dpr = devicePixelRatio;
    const parts = [...m.charts, m.band];
    const titleH = 20 * dpr;
    const headH = 26 * dpr;
    const width = Math.max(...parts.map((c) => c.u.ctx.canvas.width));
    const height = headH + parts.reduce((h, c) => h + titleH + c.u.ctx.canvas.height, 0);
    const out = document.createElement("canvas");
    out.width = width;
    out.height = height;
    const ctx = out.getContext("2d");
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, width, height);
    ctx.fillStyle = "#212121";
    ctx.textBaseline = "middle";
    ctx.font = `bold ${14 * dpr}px sans-serif`;
    const r = dash.view || viewRange(m);
    const state = m.counters.state || "—";
    ctx.fillText(`swing-hil ${m.id} · t = ${r.min.toFixed(2)} … ${r.max.toFixed(2)} s · ` +
      `state ${state} · ${new Date().toISOString()}`, 8 * dpr, headH / 2);
    let y = headH;
    for (const c of parts) {
      ctx.font = `bold ${12 * dpr}px sans-serif`;
      ctx.fillStyle = "#212121";
      ctx.fillText(c.title, 8 * dpr, y + titleH / 2);
      let x = 8 * dpr + ctx.measureText(c.title).width + 12 * dpr;
      ctx.font = `${11 * dpr}px sans-serif`;
      (c.names || []).forEach((n, i) => {
        ctx.fillStyle = PALETTE[i % PALETTE.length];
        const t = "■ " + seriesMeta(n).label;
        ctx.fillText(t, x, y + titleH / 2);
        x += ctx.measureText(t).width + 10 * dpr;
      });
      y += titleH;
      ctx.drawImage(c.u.ctx.canvas, 0, y);
      y += c.u.ctx.canvas.height;
    }
    const name = `swing-hil-${m.id}-${r.min.toFixed(2)}-${r.max.toFixed(2)}s.png`;
    const dataUrl = out.toDataURL("image/png");
    download(dataUrl, name);
    return name;
  }
  dash.exportPng = exportPng;
  dash.exportCsv = exportCsv;
  dash.setPaused = setPaused;

  // -- panel ------------------------------------------------------------------------------

  function kvRows(table, rows) {
    table.replaceChildren(...rows.map(([k, v]) => el("tr", {}, el("td", { text: k }),
      el("td", { text: v }))));
  }

  function lastFaults(m) {
    const st = m.status;
    if (st && Array.isArray(st.faults)) return st.faults.length ? st.faults.join(", ") : "none";
    const states = [...m.markers.values()].filter((mk) => mk.kind === "state" && mk.detail);
    const last = states.sort((a, b) => a.x - b.x).pop();
    if (last && Array.isArray(last.detail.fault_names))
      return last.detail.fault_names.length ? last.detail.fault_names.join(", ") : "none";
    return "—";
  }

  function renderPanel(m) {
    const c = m.counters;
    const badge = m.section.querySelector(".state-badge");
    badge.textContent = c.state || "—";
    badge.dataset.state = c.state || "";
    m.tabDot.style.background = STATE_COLORS[c.state] || "#9e9e9e";
    const sc = (m.status && m.status.counters) || {};
    const sh = (m.status && m.status.health) || {};  // the CAN interface (CTRL_HEALTH)
    kvRows(m.section.querySelector(".ctrl"), [
      ["state", fmt(c.state)],
      ["faults", lastFaults(m)],
      ["overruns", fmt(sc.overruns)],
      ["rej_crc", fmt(c.rej_crc)],
      ["rej_counter", fmt(c.rej_counter)],
      ["rej_range", fmt(c.rej_range)],
      ["rej_length", fmt(c.rej_length)],
      ["missed deadlines", fmt(sc.missed_deadlines)],
      ["step errors", fmt(sc.step_errors)],
      ["CAN state", fmt(sh.bus_state)],
      ["TEC / REC", `${fmt(sh.tx_err)} / ${fmt(sh.rx_err)}`],
      ["error frames", fmt(sh.error_frames)],
      ["TX queue full", fmt(sh.tx_full)],
      ["J1939 address", fmt(sh.j1939_address)],
    ]);
    kvRows(m.section.querySelector(".tel"), [
      ["seq", fmt(c.seq)],
      ["records received", fmt(c.records)],
      ["rate [rec/s]", fmt(c.rate_hz, 3)],
      ["last record age [s]", fmt(c.last_record_age_s, 2)],
      ["gaps / missing", `${fmt(c.gaps)} / ${fmt(c.missing)}`],
      ["restarts", fmt(c.restarts)],
      ["publisher dropped", fmt(c.dropped)],
      ["clipped", fmt(c.clipped)],
      ["invalid payloads", fmt(c.invalid)],
      ["events", fmt(c.events)],
      ["lateness [ms]", fmt(c.lateness_ms, 3)],
      ["compute [ms]", fmt(c.compute_ms, 3)],
    ]);
  }

  function renderEvents(m) {
    const list = m.section.querySelector(".events");
    const items = [...m.markers.values()].sort((a, b) => b.x - a.x).slice(0, 60);
    list.replaceChildren(...items.map((mk) => {
      const dot = el("span", { class: "dot" });
      dot.style.background = markerColor(mk);
      const li = el("li", { title: JSON.stringify(mk.detail) }, dot,
        el("span", { class: "t", text: `${mk.x.toFixed(2)} s` }), mk.label);
      li.dataset.kind = mk.kind;
      return li;
    }));
  }

  function kvTree(obj) {
    const table = el("table", { class: "kv" });
    const nested = [];
    for (const [k, v] of Object.entries(obj)) {
      if (v && typeof v === "object" && !Array.isArray(v)) nested.push([k, v]);
      else table.append(el("tr", {}, el("td", { text: k }),
        el("td", { text: Array.isArray(v) ? v.map((x) => fmt(x)).join(", ") || "[]" : fmt(v) })));
    }
    const box = el("div", {}, table);
    for (const [k, v] of nested) {
      const d = el("details", {}, el("summary", { text: k }), kvTree(v));
      if (k === "config" || k === "counters") d.open = true;
      box.append(d);
    }
    return box;
  }

  function renderStatus(m) {
    const box = m.section.querySelector(".status");
    const kids = [];
    if (m.statusError) {
      const when = m.statusTime ? new Date(m.statusTime * 1000).toLocaleTimeString() : null;
      kids.push(el("p", { class: "muted", text: m.statusError +
        (m.status && when ? ` (below: the last answer, ${when})` : "") }));
    }
    if (m.status) kids.push(kvTree(m.status));
    else if (dash.source.mode === "replay")
      kids.push(el("p", { class: "muted", text: "replay: a recording has no status queryable" }));
    else if (!m.statusError) kids.push(el("p", { class: "muted", text: "no status yet" }));
    box.replaceChildren(...kids);
  }

  function updateNotice() {
    const n = $("#notice");
    const src = dash.source;
    let text = "";
    if (!dash.connected) text = "not connected to the dashboard server; retrying…";
    else if (src.mode === "live" && !Object.keys(dash.machines).length) {
      text = src.peers === 0
        ? `not connected: no Zenoh peer reachable at ${src.where}. Is the controller ` +
          "(or hil demo) running with telemetry on, and is the endpoint right?"
        : `connected (${src.where}), waiting for telemetry on ` +
          "swing-hil/*/controller/telemetry…";
    }
    n.textContent = text;
    n.hidden = !text;
  }

  function renderSource() {
    const s = dash.source;
    const replay = s.mode === "replay";
    $("#replay").hidden = !replay;
    if (replay) {
      $("#source").textContent = `replay of ${s.file}`;
      $("#rp-play").textContent = s.playing ? "⏸ Pause" : "▶ Play";
      for (const b of document.querySelectorAll(".rp-speed"))
        b.setAttribute("aria-pressed", Number(b.dataset.speed) === s.speed ? "true" : "false");
      $("#rp-pos").textContent = `record ${s.position} / ${s.records} · t = ${s.x.toFixed(2)}` +
        ` of ${s.duration_s.toFixed(2)} s · ${s.speed}× · ` +
        (s.finished ? "end" : s.playing ? "playing" : "paused");
    } else if (s.mode === "live") {
      $("#source").textContent = `zenoh ${s.where} · peers ${s.peers === null ? "?" : s.peers}`;
    }
    updateNotice();
  }

  // -- messages ---------------------------------------------------------------------------

  function trim(m) {
    const keep = dash.init.window_s * 1.02;
    const x = m.x;
    if (x.length < 2) return;
    const limit = x[x.length - 1] - keep;
    if (x[0] >= limit) return;
    let lo = 0, hi = x.length;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (x[mid] < limit) lo = mid + 1; else hi = mid; }
    if (lo < 64 && lo < x.length / 16) return;  // trim in chunks
    x.splice(0, lo);
    for (const k of Object.keys(m.y)) m.y[k].splice(0, lo);
    const first = x[0];
    let s = 0;
    while (s + 1 < m.states.length && m.states[s + 1][0] <= first) s++;
    if (s) m.states.splice(0, s);
    for (const [id, mk] of m.markers) if (mk.x < first - 1) m.markers.delete(id);
  }

  function onData(msg) {
    const m = machine(msg.machine);
    if (msg.reset) {
      m.x.length = 0;
      for (const k of Object.keys(m.y)) m.y[k].length = 0;
      m.states = [];
      m.markers.clear();
    } else if (msg.drop) {
      const n = Math.max(0, m.x.length - msg.drop);
      m.x.length = n;
      for (const k of Object.keys(m.y)) m.y[k].length = n;
    }
    for (const v of msg.x) m.x.push(v);
    for (const [k, vals] of Object.entries(msg.y)) {
      const arr = m.y[k] || (m.y[k] = []);
      for (const v of vals) arr.push(v);
    }
    trim(m);
    m.dirty = true;
  }

  function onMessage(msg) {
    dash.messages++;
    switch (msg.type) {
      case "init":
        dash.init = msg;
        if (!dash.timer)
          dash.timer = setInterval(tick, Math.max(16, 1000 / (msg.display_hz || 10)));
        break;
      case "source":
        dash.source = msg.source;
        renderSource();
        break;
      case "machine":
        machine(msg.machine);
        break;
      case "data":
        onData(msg);
        break;
      case "states": {
        const m = machine(msg.machine);
        for (const s of msg.states) m.states.push(s);
        m.dirty = true;
        break;
      }
      case "markers": {
        const m = machine(msg.machine);
        for (const mk of msg.markers) m.markers.set(mk.id, mk);
        m.dirty = true;
        renderEvents(m);
        break;
      }
      case "counters": {
        const m = machine(msg.machine);
        m.counters = msg.counters;
        renderPanel(m);
        break;
      }
      case "status": {
        const m = machine(msg.machine);
        m.status = msg.status;
        m.statusError = msg.error;
        m.statusTime = msg.t_wall;
        renderStatus(m);
        renderPanel(m);
        break;
      }
      default:
        break;
    }
  }

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/ws`);
    dash.ws = ws;
    ws.onopen = () => {
      dash.connected = true;
      dash.columns = 0;
      $("#conn").textContent = "connected";
      $("#conn").dataset.conn = "open";
      sendView();
      updateNotice();
    };
    ws.onmessage = (ev) => {  // one message, or one push: an array applied as a whole
      const data = JSON.parse(ev.data);
      for (const msg of Array.isArray(data) ? data : [data]) onMessage(msg);
    };
    ws.onclose = () => {
      dash.connected = false;
      $("#conn").textContent = "disconnected";
      $("#conn").dataset.conn = "closed";
      updateNotice();
      setTimeout(connect, 1000);
    };
  }

  function replayControl(msg) {
    if (dash.ws && dash.ws.readyState === 1)
      dash.ws.send(JSON.stringify({ type: "replay", ...msg }));
  }

  $("#pause").addEventListener("click", () => setPaused(!dash.paused));
  $("#export-csv").addEventListener("click", exportCsv);
  $("#export-png").addEventListener("click", exportPng);
  $("#rp-play").addEventListener("click",
    () => replayControl({ action: dash.source.playing ? "pause" : "play" }));
  for (const b of document.querySelectorAll(".rp-speed"))
    b.addEventListener("click", () => replayControl({ action: "speed", speed: Number(b.dataset.speed) }));
  $("#rp-step").addEventListener("click", () => replayControl({ action: "step", records: 1 }));
  $("#rp-step-s").addEventListener("click", () => replayControl({ action: "step", seconds: 1 }));
  $("#rp-restart").addEventListener("click", () => replayControl({ action: "restart" }));
  window.addEventListener("resize", () => { resize(); render(true); });
  document.addEventListener("dblclick", () => {
    if (dash.zoom) { dash.zoom = null; render(true); }
  });

  function tick() {
    render(false);
    if (dash.active && dash.machines[dash.active].built) sendView();
  }

  connect();
})();
