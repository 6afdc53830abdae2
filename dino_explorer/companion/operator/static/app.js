// The operator page: polls api/feed and draws the trace, the triggers and the status.
// Everything from the feed is put into the page as text (textContent) or numbers, never as HTML.
"use strict";
(() => {
  const POLL_MS = 250; // a trigger shows well within a second of its MAVLink message
  const WINDOW_S = 180;
  const MAX_POINTS = 900;
  const W = 600, H = 160;
  const SVGNS = "http://www.w3.org/2000/svg";
  const token = new URLSearchParams(location.search).get("token") || "";
  const url = (path, query) => {
    const q = [query, token ? "token=" + encodeURIComponent(token) : ""].filter(Boolean).join("&");
    return q ? path + "?" + q : path;
  };
  const $ = (id) => document.getElementById(id);
  const el = (tag, cls, text) => {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = String(text);
    return e;
  };
  const num = (v, digits) => (typeof v === "number" && isFinite(v) ? v.toPrecision(digits || 3) : "-");

  const ratio = (v) => (typeof v === "number" && isFinite(v) ? (v >= 10 ? String(Math.round(v)) : v.toFixed(1)) : "-");

  const trace = []; // [step, t_s, s, smoothed, threshold]
  let since = -1;
  let shown = "";
  let triggerTimes = [];
  const firstShown = new Map(); // seq -> when this page first showed it (ms since the epoch)

  function polyline(points, cls) {
    const p = document.createElementNS(SVGNS, "polyline");
    p.setAttribute("class", cls);
    p.setAttribute("points", points.join(" "));
    return p;
  }

  function drawTrace() {
    const svg = $("trace");
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    svg.dataset.last = trace.length ? String(trace[trace.length - 1][0]) : "-1";
    const pts = trace.filter((p) => p[1] !== null);
    if (!pts.length) return;
    const tEnd = pts[pts.length - 1][1];
    const t0 = Math.max(tEnd - WINDOW_S, pts[0][1]);
    const span = Math.max(tEnd - t0, 1);
    const vis = pts.filter((p) => p[1] >= t0);
    let ymax = 1e-9;
    for (const p of vis) {
      if (p[3] !== null) ymax = Math.max(ymax, p[3]);
      if (p[4] !== null) ymax = Math.max(ymax, p[4]);
    }
    ymax *= 1.15;
    const X = (t) => (((t - t0) / span) * W).toFixed(1);
    const Y = (v) => (H - (v / ymax) * (H - 8)).toFixed(1);
    for (const [col, cls] of [[3, "s"], [4, "t"]]) {
      let run = [];
      for (const p of vis) {
        if (p[col] === null) {
          if (run.length > 1) svg.appendChild(polyline(run, cls));
          run = [];
        } else run.push(X(p[1]) + "," + Y(p[col]));
      }
      if (run.length > 1) svg.appendChild(polyline(run, cls));
    }
    for (const t of triggerTimes) {
      if (t < t0 || t > tEnd) continue;
      const l = document.createElementNS(SVGNS, "line");
      l.setAttribute("class", "g");
      l.setAttribute("x1", X(t)); l.setAttribute("x2", X(t));
      l.setAttribute("y1", "0"); l.setAttribute("y2", String(H));
      svg.appendChild(l);
    }
    svg.dataset.points = String(vis.length);
    $("now").textContent = "t = " + tEnd.toFixed(1) + " s";
  }

  function whereText(w) {
    if (!w) return "where: -";
    const cols = w.grid[1];
    const parts = w.regions.map((r, i) =>
      "row " + (Math.floor(r / cols) + 1) + " col " + ((r % cols) + 1) + " (x" + ratio(w.ratios[i]) + ")");
    return "where (" + (w.scale === "slow" ? "slow change" : "one step") + "): " + parts.join(", ");
  }

  function thumb(v) {
    const box = el("div", "thumb");
    if (v.thumb) {
      const img = el("img");
      img.alt = "trigger " + v.seq;
      img.src = url("api/thumb", "seq=" + encodeURIComponent(v.seq));
      box.appendChild(img); // the regions are drawn into the JPEG itself
    } else if (v.where) {
      v.where.boxes.forEach((b, i) => { // no frame kept (an earlier start): the regions alone
        const d = el("div", i === 0 ? "box" : "box minor");
        d.style.left = b[0] * 100 + "%"; d.style.top = b[1] * 100 + "%";
        d.style.width = (b[2] - b[0]) * 100 + "%"; d.style.height = (b[3] - b[1]) * 100 + "%";
        box.appendChild(d);
      });
    }
    return box;
  }

  function drawTriggers(list) {
    triggerTimes = list.map((v) => v.t_s).filter((t) => t !== null);
    const key = JSON.stringify(list.map((v) => [v.seq, v.thumb, v.clip_ready]));
    if (key === shown) return;
    shown = key;
    const ol = $("triggers");
    while (ol.firstChild) ol.removeChild(ol.firstChild);
    $("none").hidden = list.length > 0;
    for (const v of list) {
      const li = el("li");
      li.dataset.seq = String(v.seq);
      if (!firstShown.has(v.seq)) firstShown.set(v.seq, Date.now());
      li.dataset.shownMs = String(firstShown.get(v.seq));
      li.appendChild(thumb(v));
      const meta = el("div", "meta");
      meta.appendChild(el("b", "", "#" + v.seq));
      const when = typeof v.utc_ms === "number" ? new Date(v.utc_ms).toISOString().replace("T", " ").slice(0, 19) : "";
      meta.appendChild(el("span", "dim", " " + when + " UTC, t = " + num(v.t_s, 5) + " s"));
      meta.appendChild(el("div", "", "S = " + num(v.score) + "  threshold = " + num(v.threshold)));
      meta.appendChild(el("div", "dim", whereText(v.where)));
      const clip = el("div");
      if (v.clip && v.clip_ready) {
        const a = el("a", "", "clip " + v.clip);
        a.href = url(encodeURIComponent(v.clip), "");
        a.setAttribute("download", v.clip);
        clip.appendChild(a);
      } else clip.textContent = v.clip ? "clip " + v.clip + " (not on disk yet, or gone)" : "no clip";
      meta.appendChild(clip);
      li.appendChild(meta);
      ol.appendChild(li);
    }
  }

  const STATUS = [["link", "link"], ["fps", "camera fps"], ["camera", "camera"], ["analysed", "analysed"],
    ["skipped", "skipped"], ["bsr", "BSR"]];
  const INFO = [["encoder", "encoder"], ["motion", "motion"], ["score", "score"]];

  function drawStatus(s, info, count) {
    const box = $("status");
    while (box.firstChild) box.removeChild(box.firstChild);
    for (const [k, label] of STATUS) {
      if (!(k in s)) continue;
      const v = typeof s[k] === "number" ? (Number.isInteger(s[k]) ? String(s[k]) : num(s[k])) : String(s[k]);
      // link states: companion/mavlink/link.py ("up", "lost", "no-vehicle", "closed"; "disabled": off)
      const bad = (k === "link" && v !== "up" && v !== "disabled") || (k === "camera" && v !== "ok");
      box.appendChild(el("span", "chip" + (bad ? " bad" : ""), label + ": " + v));
    }
    for (const [k, label] of INFO) if (k in info) box.appendChild(el("span", "chip", label + ": " + info[k]));
    $("count").textContent = "(" + count + " so far)";
  }

  async function poll() {
    try {
      const r = await fetch(url("api/feed", "since=" + since), { cache: "no-store" });
      if (!r.ok) throw new Error("HTTP " + r.status);
      const d = await r.json();
      if (d.step < since) { trace.length = 0; since = -1; } // the daemon started again
      for (const p of d.trace) trace.push(p);
      if (trace.length > MAX_POINTS) trace.splice(0, trace.length - MAX_POINTS);
      if (trace.length) since = trace[trace.length - 1][0];
      drawTriggers(d.triggers);
      drawTrace();
      drawStatus(d.status, d.info, d.count);
      $("conn").textContent = "live";
      $("conn").className = "chip good";
    } catch (e) {
      $("conn").textContent = "no feed (" + e.message + ")";
      $("conn").className = "chip bad";
    }
    setTimeout(poll, POLL_MS);
  }

  const base = location.pathname.replace(/[^/]*$/, "");
  $("wsurl").textContent = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + base + "ws" +
    (token ? "?token=<token>" : "");
  poll();
})();
