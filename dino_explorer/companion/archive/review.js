// The archive page's Phase 2 form: verdicts kept in localStorage, exported as review_form.csv.
(function () {
  "use strict";
  const spec = JSON.parse(document.getElementById("form-spec").textContent);
  const key = "dino-explorer-review:" + location.pathname;
  const reviewer = document.getElementById("reviewer");
  const status = document.getElementById("status");
  const triggers = Array.from(document.querySelectorAll("figure.trigger"));
  let saved = {};
  try { saved = JSON.parse(localStorage.getItem(key) || "{}"); } catch (e) { saved = {}; }
  const id = (fig) => fig.dataset.video + "@" + fig.dataset.t;

  function quote(v) {
    const s = String(v);
    return /[",\n\r]/.test(s) ? '"' + s.replace(/"/g, '""') + '"' : s;
  }
  function save() {
    const verdicts = {};
    for (const fig of triggers) {
      const v = fig.querySelector("select.verdict").value;
      if (v) verdicts[id(fig)] = v;
    }
    try { localStorage.setItem(key, JSON.stringify({ reviewer: reviewer.value, verdicts: verdicts })); } catch (e) { /* private mode */ }
    const judged = Object.keys(verdicts).length;
    status.textContent = judged + " of " + triggers.length + " trigger(s) judged";
  }
  // the review kit's form: reviewer,trigger_s,verdict,clip (+ video when several videos are in one file)
  function csv(video) {
    const cols = spec.columns.slice();
    if (video === null) cols.push("video");
    const lines = [cols.join(",")];
    for (const fig of triggers) {
      if (video !== null && fig.dataset.video !== video) continue;
      const row = [reviewer.value.trim(), fig.dataset.t, fig.querySelector("select.verdict").value, fig.dataset.clip];
      if (video === null) row.push(fig.dataset.video);
      lines.push(row.map(quote).join(","));
    }
    return lines.join("\n") + "\n";
  }
  function download(name, text) {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(new Blob([text], { type: "text/csv" }));
    a.download = name;
    document.body.appendChild(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 0);
  }
  function exportForm(video) {
    if (!reviewer.value.trim()) { status.textContent = "enter a reviewer name first"; reviewer.focus(); return; }
    download(video === null ? "review_form.csv" : video + ".review_form.csv", csv(video));
  }

  reviewer.value = (saved.reviewer || new URLSearchParams(location.search).get("reviewer") || "");
  for (const fig of triggers) {
    const sel = fig.querySelector("select.verdict");
    sel.value = (saved.verdicts || {})[id(fig)] || "";
    sel.addEventListener("change", save);
  }
  reviewer.addEventListener("input", save);
  document.getElementById("export-all").addEventListener("click", () => exportForm(null));
  for (const b of document.querySelectorAll("button.export-video")) {
    b.addEventListener("click", () => exportForm(b.dataset.video));
  }
  save();
  window.reviewForm = { csv: csv, exportForm: exportForm, count: triggers.length };
})();
