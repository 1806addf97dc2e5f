// Renders the figures of /v1/missions/{id}/figure; an API key may be passed as #key=... (never sent
// to the server in the URL: the fragment stays in the browser and goes out as a Bearer header).
"use strict";
(function () {
  const missionId = document.body.dataset.mission;
  const status = document.getElementById("status");
  const key = new URLSearchParams(window.location.hash.slice(1)).get("key");
  const headers = key ? { Authorization: "Bearer " + key } : {};

  const errors = [];
  window.addEventListener("error", function (ev) {
    errors.push(String(ev.message || ev));
    document.body.dataset.errors = String(errors.length);
    status.textContent = "script error: " + errors[errors.length - 1];
  });

  function fail(msg) {
    status.textContent = msg;
    status.className = "error";
    document.body.dataset.state = "error";
  }

  async function main() {
    const resp = await fetch("/v1/missions/" + missionId + "/figure", { headers: headers });
    if (!resp.ok) {
      let msg = resp.status + " " + resp.statusText;
      try { msg = (await resp.json()).message || msg; } catch (e) { /* not JSON */ }
      if (resp.status === 409 && /queued|planning/.test(msg)) {  // not planned yet: wait for it
        status.textContent = "waiting for the plan (" + msg + ")";
        setTimeout(function () { main().catch(function (err) { fail("viewer error: " + err); }); }, 2000);
        return;
      }
      fail("cannot show the plan: " + msg);
      return;
    }
    const fig = await resp.json();
    const scene = document.getElementById("scene");
    const gantt = document.getElementById("gantt");
    await Plotly.newPlot(scene, fig.scene.data, fig.scene.layout, { responsive: true });
    await Plotly.addFrames(scene, fig.scene.frames || []);
    await Plotly.newPlot(gantt, fig.gantt.data, fig.gantt.layout, { responsive: true });
    const times = (fig.scene.layout.meta || {}).times || [];
    scene.on("plotly_sliderchange", function (ev) {
      const t = times[ev.slider.active] || 0;
      Plotly.relayout(gantt, { "shapes[0].x0": t, "shapes[0].x1": t });
    });
    const trajectories = scene.data.filter(function (t) { return t.meta && t.meta.kind === "trajectory"; });
    status.textContent = fig.uavs.length + " UAVs, " + trajectories.length + " trajectories";
    document.body.dataset.trajectories = String(trajectories.length);
    document.body.dataset.state = "ready";
  }

  main().catch(function (err) { fail("viewer error: " + err); console.error(err); });
})();
