// The live flight monitor: the flight's plan (2D map, 3D scene, timeline) with each vehicle's position,
// flown track and phase from the flight's event stream (/v1/missions/{id}/flights/{fid}/events). An API key
// may be passed as #key=... (it stays in the browser and goes out as a Bearer header, as in viewer.js).
"use strict";
(function () {
  const body = document.body;
  const base = "/v1/missions/" + body.dataset.mission + "/flights/" + body.dataset.flight;
  const status = document.getElementById("status");
  const key = new URLSearchParams(window.location.hash.slice(1)).get("key");
  const headers = key ? { Authorization: "Bearer " + key } : {};
  const map = document.getElementById("map");
  const scene = document.getElementById("scene");
  const gantt = document.getElementById("gantt");
  const rows = document.querySelector("#vehicles tbody");

  const errors = [];
  window.addEventListener("error", function (ev) {
    errors.push(String(ev.message || ev));
    body.dataset.errors = String(errors.length);
    status.textContent = "script error: " + errors[errors.length - 1];
  });

  function fail(msg) {
    status.textContent = msg;
    status.className = "error";
    body.dataset.state = "error";
  }

  async function getJson(url) {
    const resp = await fetch(url, { headers: headers });
    if (!resp.ok) {
      let msg = resp.status + " " + resp.statusText;
      try { msg = (await resp.json()).message || msg; } catch (e) { /* not JSON */ }
      throw new Error(msg);
    }
    return resp.json();
  }

  // per UAV: its colour, the index of its traces in each plot, what was seen
  const uavs = {};
  let replansShown = 0;
  let updates = 0;

  function colourOf(fig, uav, i) {
    const tr = fig.scene.data.find(function (t) { return t.meta && t.meta.kind === "trajectory" && t.meta.uav === uav; });
    return (tr && tr.line && tr.line.color) || ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd"][i % 5];
  }

  function obstacleFootprints(fig) {
    // the obstacles' mesh triangles seen from above: their union is each obstacle's footprint
    const mesh = fig.scene.data.find(function (t) { return t.meta && t.meta.kind === "obstacles"; });
    const x = [], y = [];
    if (mesh && mesh.i) {
      for (let n = 0; n < mesh.i.length; n++) {
        for (const v of [mesh.i[n], mesh.j[n], mesh.k[n], mesh.i[n]]) { x.push(mesh.x[v]); y.push(mesh.y[v]); }
        x.push(null); y.push(null);
      }
    }
    return { x: x, y: y, mode: "lines", fill: "toself", fillcolor: "rgba(140,140,140,0.45)",
             line: { color: "rgba(110,110,110,0.6)", width: 0.5 }, name: "obstacles", hoverinfo: "skip",
             meta: { kind: "obstacles" } };
  }

  function mapTraces(fig) {
    const out = [obstacleFootprints(fig)];
    for (const t of fig.scene.data) {
      const kind = t.meta && t.meta.kind;
      if (kind === "trajectory") {
        out.push({ x: t.x, y: t.y, mode: "lines", name: t.name, line: { color: t.line.color, dash: "dash", width: 2 },
                   legendgroup: t.meta.uav, meta: { kind: "planned", uav: t.meta.uav } });
      } else if (kind === "tasks" || kind === "depot") {
        out.push({ x: t.x, y: t.y, text: t.text, mode: "markers+text", textposition: "top center", name: kind,
                   marker: { size: kind === "depot" ? 12 : 8, symbol: kind === "depot" ? "square" : "diamond",
                             color: "#333" }, meta: { kind: kind } });
      }
    }
    return out;
  }

  function sceneTraces(fig) {
    // the plan's scene without its slider-driven "now" markers (the live markers take their place)
    return fig.scene.data.filter(function (t) { return !(t.meta && t.meta.kind === "marker"); }).map(function (t) {
      if (t.meta && t.meta.kind === "trajectory") {
        return Object.assign({}, t, { line: Object.assign({}, t.line, { dash: "dash" }) });
      }
      return t;
    });
  }

  async function addVehicleTraces(uav, colour) {
    const u = uavs[uav];
    const n2 = map.data.length, n3 = scene.data.length;
    await Plotly.addTraces(map, [
      { x: [], y: [], mode: "lines", name: uav + " flown", line: { color: colour, width: 3 },
        legendgroup: uav, meta: { kind: "flown", uav: uav } },
      { x: [], y: [], mode: "markers+text", text: [uav], textposition: "bottom center", name: uav + " now",
        marker: { size: 14, color: colour, line: { color: "black", width: 1.5 } }, showlegend: false,
        meta: { kind: "live", uav: uav } }]);
    await Plotly.addTraces(scene, [
      { type: "scatter3d", x: [], y: [], z: [], mode: "lines", name: uav + " flown",
        line: { color: colour, width: 6 }, meta: { kind: "flown", uav: uav } },
      { type: "scatter3d", x: [], y: [], z: [], mode: "markers", name: uav + " now", showlegend: false,
        marker: { size: 7, color: colour, line: { color: "black", width: 1 } }, meta: { kind: "live", uav: uav } }]);
    u.map = { flown: n2, live: n2 + 1 };
    u.scene = { flown: n3, live: n3 + 1 };
  }

  async function drawFlown(samples) {
    const by = {};
    for (const s of samples) { (by[s.uav] = by[s.uav] || []).push(s); }
    for (const uav of Object.keys(by)) {
      const u = uavs[uav];
      if (!u) continue;
      const xs = by[uav].map(function (s) { return s.x; }), ys = by[uav].map(function (s) { return s.y; });
      const zs = by[uav].map(function (s) { return s.z; });
      u.flownPoints += xs.length;
      await Plotly.extendTraces(map, { x: [xs], y: [ys] }, [u.map.flown]);
      await Plotly.extendTraces(scene, { x: [xs], y: [ys], z: [zs] }, [u.scene.flown]);
    }
  }

  function row(uav, v) {
    const u = uavs[uav];
    if (!u.row) {
      u.row = document.createElement("tr");
      for (let i = 0; i < 9; i++) u.row.appendChild(document.createElement("td"));
      const sw = document.createElement("span");
      sw.className = "swatch";
      sw.style.background = u.colour;
      u.row.cells[0].appendChild(sw);
      u.row.cells[0].appendChild(document.createTextNode(uav));
      rows.appendChild(u.row);
    }
    const cells = u.row.cells;
    const fmt = function (x) { return x === null || x === undefined ? "–" : Number(x).toFixed(1); };
    cells[1].textContent = v.vehicle;
    cells[2].textContent = v.phase + (v.abort ? " (abort: " + v.abort + (v.abort_confirmed ? ", confirmed" : "") + ")" : "");
    cells[3].textContent = v.mode || "–";
    cells[4].textContent = Object.keys(v.reached || {}).length + " / " + (v.tasks || []).length;
    cells[5].textContent = fmt(v.delay);
    cells[6].textContent = fmt(v.eta);
    cells[7].textContent = v.battery === null || v.battery === undefined ? "–" : v.battery.toFixed(0) + " %";
    cells[8].textContent = v.position ? v.position.map(function (c) { return c.toFixed(1); }).join(", ") : "–";
  }

  async function update(st) {
    // one restyle / extend per plot for every vehicle at once (each call redraws the plot)
    updates += 1;
    const live = { map: [], scene: [], x: [], y: [], z: [] };
    const flown = { map: [], scene: [], x: [], y: [], z: [] };
    const reachedBy = { idx: [], x: [], y: [], text: [] };
    for (const uav of Object.keys(st.vehicles)) {
      const v = st.vehicles[uav];
      const u = uavs[uav];
      if (!u) continue;
      row(uav, v);
      u.phase = v.phase;
      const reached = v.reached || {};
      const ts = Object.keys(reached).map(function (k) { return reached[k]; });
      reachedBy.idx.push(u.gantt);
      reachedBy.x.push(ts);
      reachedBy.y.push(ts.map(function () { return uav; }));
      reachedBy.text.push(Object.keys(reached));
      if (!v.position) continue;
      const p = v.position;
      live.map.push(u.map.live); live.scene.push(u.scene.live);
      live.x.push([p[0]]); live.y.push([p[1]]); live.z.push([p[2]]);
      if (!u.last || Math.hypot(p[0] - u.last[0], p[1] - u.last[1], p[2] - u.last[2]) > 0.5) {
        u.moves += 1;
        u.last = p;
        flown.map.push(u.map.flown); flown.scene.push(u.scene.flown);  // the track between stored samples
        flown.x.push([p[0]]); flown.y.push([p[1]]); flown.z.push([p[2]]);
      }
    }
    if (live.map.length) {
      await Plotly.restyle(map, { x: live.x, y: live.y }, live.map);
      await Plotly.restyle(scene, { x: live.x, y: live.y, z: live.z }, live.scene);
    }
    if (flown.map.length) {
      await Plotly.extendTraces(map, { x: flown.x, y: flown.y }, flown.map);
      await Plotly.extendTraces(scene, { x: flown.x, y: flown.y, z: flown.z }, flown.scene);
    }
    const ganttUpdate = { x: reachedBy.x, y: reachedBy.y, text: reachedBy.text };
    if (st.mission_time !== null) {
      await Plotly.update(gantt, ganttUpdate, { "shapes[0].x0": st.mission_time, "shapes[0].x1": st.mission_time },
                          reachedBy.idx);
    } else if (reachedBy.idx.length) {
      await Plotly.restyle(gantt, ganttUpdate, reachedBy.idx);
    }
    if ((st.replans || 0) > replansShown) {
      replansShown = st.replans;
      await showReplan();
    }
    status.textContent = "flight " + st.state + (st.mission_time !== null ? " · mission time " +
      st.mission_time.toFixed(1) + " s" : "") + " · " + Object.keys(st.vehicles).length + " vehicles" +
      (replansShown ? " · " + replansShown + " re-plan(s)" : "");
    body.dataset.flightState = st.state;
    body.dataset.updates = String(updates);
    body.dataset.moves = Object.keys(uavs).map(function (k) { return k + ":" + uavs[k].moves; }).join(",");
    body.dataset.phases = Object.keys(uavs).map(function (k) { return k + ":" + uavs[k].phase; }).join(",");
  }

  async function showReplan() {
    // the plan flown now (the flight's figure follows its re-plans): its trajectories drawn dotted
    const fig = await getJson(base + "/figure");
    for (const t of fig.scene.data) {
      if (!(t.meta && t.meta.kind === "trajectory")) continue;
      await Plotly.addTraces(map, [{ x: t.x, y: t.y, mode: "lines", name: t.meta.uav + " re-planned",
                                     line: { color: t.line.color, dash: "dot", width: 3 },
                                     meta: { kind: "replanned", uav: t.meta.uav } }]);
      await Plotly.addTraces(scene, [Object.assign({}, t, { name: t.meta.uav + " re-planned",
                                                            line: Object.assign({}, t.line, { dash: "dot" }),
                                                            meta: { kind: "replanned", uav: t.meta.uav } })]);
    }
  }

  async function stream(onEvent) {
    // the flight's server-sent events (fetch, so the API key can go in a header); ends with the flight
    const resp = await fetch(base + "/events", { headers: headers });
    if (!resp.ok || !resp.body) throw new Error("event stream: " + resp.status + " " + resp.statusText);
    const reader = resp.body.getReader();
    const decoder = new TextDecoder();
    let buf = "";
    for (;;) {
      const got = await reader.read();
      if (got.done) return;
      buf = (buf + decoder.decode(got.value, { stream: true })).replace(/\r\n/g, "\n");
      let cut;
      while ((cut = buf.indexOf("\n\n")) >= 0) {
        const chunk = buf.slice(0, cut);
        buf = buf.slice(cut + 2);
        const data = chunk.split("\n").filter(function (l) { return l.indexOf("data:") === 0; })
          .map(function (l) { return l.slice(5).replace(/^ /, ""); }).join("\n");
        if (data) await onEvent(JSON.parse(data));
      }
    }
  }

  async function main() {
    const fig = await getJson(base + "/figure");
    const first = await getJson(base);
    const layout3d = Object.assign({}, fig.scene.layout, { sliders: [], updatemenus: [] });
    await Plotly.newPlot(scene, sceneTraces(fig), layout3d, { responsive: true });
    await Plotly.newPlot(map, mapTraces(fig), {
      title: "Map (local E, N m)", xaxis: { title: { text: "east (m)" } },
      yaxis: { title: { text: "north (m)" }, scaleanchor: "x", scaleratio: 1 },
      margin: { l: 50, r: 10, t: 40, b: 40 }, legend: { orientation: "h" } }, { responsive: true });
    await Plotly.newPlot(gantt, fig.gantt.data, fig.gantt.layout, { responsive: true });
    const names = Object.keys(first.vehicles);
    for (let i = 0; i < names.length; i++) {
      const uav = names[i];
      uavs[uav] = { colour: colourOf(fig, uav, i), moves: 0, flownPoints: 0, last: null, phase: null };
      await addVehicleTraces(uav, uavs[uav].colour);
      uavs[uav].gantt = gantt.data.length;
      await Plotly.addTraces(gantt, [{ type: "scatter", x: [], y: [], mode: "markers", name: uav + " reached",
                                       marker: { symbol: "diamond", size: 11, color: "black" },
                                       hovertemplate: "%{text} reached at %{x:.1f} s<extra></extra>",
                                       meta: { kind: "reached", uav: uav } }]);
    }
    body.dataset.vehicles = String(map.data.filter(function (t) { return t.meta && t.meta.kind === "live"; }).length);
    const stored = await getJson(base + "/tracks?format=json");
    await drawFlown(stored.samples);
    await update(first);
    body.dataset.state = "live";
    await stream(update);
    // the flight ended: the stored tracks, whole, in place of what the stream drew
    const all = await getJson(base + "/tracks?format=json");
    for (const uav of Object.keys(uavs)) {
      const u = uavs[uav];
      const mine = all.samples.filter(function (s) { return s.uav === uav; });
      await Plotly.restyle(map, { x: [mine.map(function (s) { return s.x; })], y: [mine.map(function (s) { return s.y; })] },
                           [u.map.flown]);
      await Plotly.restyle(scene, { x: [mine.map(function (s) { return s.x; })], y: [mine.map(function (s) { return s.y; })],
                                    z: [mine.map(function (s) { return s.z; })] }, [u.scene.flown]);
      u.flownPoints = mine.length;
    }
    body.dataset.flown = Object.keys(uavs).map(function (k) { return k + ":" + uavs[k].flownPoints; }).join(",");
    body.dataset.state = "ended";
  }

  main().catch(function (err) { fail("monitor error: " + err); console.error(err); });
})();
