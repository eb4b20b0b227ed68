// Mapping panel of the researcher dashboard (app/templates/dashboard_fit.html): shows the latest
// fit from GET /api/v1/fits/latest and refits with POST /api/v1/fits, sending the page's CSRF
// token (<meta name="csrf-token">) because the dashboard cookie authorises the request.
(function () {
  "use strict";
  const API = "/api/v1";
  const body = document.getElementById("tdbm-fit-body");
  const errorBox = document.getElementById("tdbm-fit-error");
  const statusBox = document.getElementById("tdbm-fit-status");
  const form = document.getElementById("tdbm-fit-refit");
  const button = document.getElementById("tdbm-fit-refit-button");

  function el(tag, text, attrs) {
    const node = document.createElement(tag);
    if (text !== undefined && text !== null) node.textContent = text;
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
    return node;
  }
  function num(v, digits) { return v === null || v === undefined ? "–" : Number(v).toFixed(digits); }
  function table(caption, columns, rows) {
    const t = el("table");
    t.appendChild(el("caption", caption));
    const head = el("tr");
    head.appendChild(el("th", ""));
    columns.forEach(c => head.appendChild(el("th", c, {scope: "col"})));
    t.appendChild(head);
    rows.forEach(([name, cells]) => {
      const tr = el("tr");
      tr.appendChild(el("th", name, {scope: "row"}));
      cells.forEach(c => { const td = el("td"); c(td); tr.appendChild(td); });
      t.appendChild(tr);
    });
    return t;
  }
  function coefCell(value, low, high) {
    return td => {
      td.appendChild(document.createTextNode(num(value, 2)));
      if (low !== undefined) {
        td.appendChild(el("br"));
        td.appendChild(el("span", `[${num(low, 2)}, ${num(high, 2)}]`, {class: "ci"}));
      }
    };
  }
  function mapTable(caption, part, boot) {
    const cols = [...part.features, "intercept"];
    const rows = Object.entries(part.coefficients).map(([key, coefs]) => [key, coefs.map(
      (c, j) => boot ? coefCell(c, boot[key].low[j], boot[key].high[j]) : coefCell(c))]);
    return table(caption, cols, rows);
  }
  function render(fit) {
    body.replaceChildren();
    const boot = fit.bootstrap;
    const range = fit.response_id_min === null ? "" :
      `, response ids ${fit.response_id_min}–${fit.response_id_max}`;
    const head = el("p");
    head.appendChild(el("strong", `Fit ${fit.id}`));
    head.appendChild(document.createTextNode(
      ` (${fit.created_at}): ${fit.n_responses} responses, ${fit.n_participants} participants,` +
      ` ${fit.n_clips} clips${range}, feature set ${fit.feature_set || "paper"}, method ` +
      `${(fit.params || {}).method || "lasso_ols"}. `));
    head.appendChild(el("a", "Download JSON", {href: `${API}/fits/${fit.id}`,
                                               download: `fit-${fit.id}.json`}));
    body.appendChild(head);
    const ci = boot ? ` — bootstrap ${Math.round(100 * boot.level)} % intervals over ` +
      `${boot.n_boot} participant resamples` : "";
    body.appendChild(mapTable("Behaviour map B_behavior (scaled features)" + ci, fit.behavior,
                              boot && boot.behavior));
    body.appendChild(mapTable("Attention map B_attention" + ci, fit.attention,
                              boot && boot.attention));
    body.appendChild(mapTable("Safety score S_TDBM (high = safe)",
      {features: fit.s_tdbm.features, coefficients: {S_TDBM: fit.s_tdbm.coefficients}},
      boot && {S_TDBM: boot.s_tdbm}));
    const targets = Object.keys(fit.loocv_mae);
    const cvRows = [["leave-one-out MAE", targets.map(k => coefCell(fit.loocv_mae[k]))]];
    if (fit.loco_mae) cvRows.push(["leave-one-clip-out MAE",
                                   targets.map(k => coefCell(fit.loco_mae[k]))]);
    if (fit.reliability) cvRows.push(["Krippendorff's α (interval)",
                                      targets.map(k => coefCell(fit.reliability.alpha[k]))]);
    body.appendChild(table("Cross-validation and inter-rater reliability", targets, cvRows));
    const evr = fit.pca.explained_variance_ratio;
    const ev = boot && boot.explained_variance_ratio;
    body.appendChild(table("PCA of the behaviour ratings", evr.map((_, i) => `PC${i + 1}`), [
      ["explained variance %", evr.map((v, i) => coefCell(100 * v,
        ev ? 100 * ev.low[i] : undefined, ev ? 100 * ev.high[i] : undefined))]]));
    if (fit.pca.pc1_loadings) {
      const keys = Object.keys(fit.pca.pc1_loadings);
      body.appendChild(table("PC1 loadings", keys,
        [["PC1", keys.map(k => coefCell(fit.pca.pc1_loadings[k]))]]));
    }
    const captions = {lasso: "Lasso convergence, log10 α (Fig. 4)",
                      pca_labels: "PC1–PC2 / PC1–PC3 by label (Fig. 6)",
                      pca_attention: "PC1–PC2 / PC1–PC3 by mean attention (Fig. 7)"};
    fit.figures.forEach(name => {
      const fig = el("figure");
      fig.appendChild(el("img", null, {src: `${API}/fits/${fit.id}/figures/${name}.png`,
                                       alt: captions[name] || name, loading: "lazy"}));
      fig.appendChild(el("figcaption", captions[name] || name));
      body.appendChild(fig);
    });
  }
  function showError(message) {
    errorBox.textContent = message;
    errorBox.hidden = !message;
  }
  function detail(payload) {
    const d = payload && payload.detail;
    if (typeof d === "string") return d;
    if (Array.isArray(d)) return d.map(e => (e.field ? `${e.field}: ` : "") + e.msg).join("; ");
    return JSON.stringify(d);
  }
  async function load() {
    const r = await fetch(`${API}/fits/latest`, {credentials: "same-origin"});
    if (r.status === 404) {
      body.replaceChildren(el("p", "No fit yet: press Refit once responses are in."));
      return;
    }
    if (!r.ok) { showError(`Could not load the latest fit (${r.status}).`); return; }
    render(await r.json());
  }
  function features(name) {
    const text = form.elements[name].value.trim();
    return text ? text.split(",").map(s => s.trim()).filter(Boolean) : null;
  }
  const csrf = document.querySelector('meta[name="csrf-token"]');
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    button.disabled = true;
    showError("");
    statusBox.textContent = "Refitting…";
    const request = {feature_set: form.elements.feature_set.value,
                     method: form.elements.method.value};
    const b = features("behavior_features"), a = features("attention_features");
    if (b) request.behavior_features = b;
    if (a) request.attention_features = a;
    try {
      const r = await fetch(`${API}/fits`, {method: "POST", credentials: "same-origin",
        headers: {"Content-Type": "application/json", "X-CSRF-Token": csrf ? csrf.content : ""},
        body: JSON.stringify(request)});
      const payload = await r.json();
      if (r.status === 201) { render(payload); statusBox.textContent = `Fit ${payload.id} stored.`; }
      else { statusBox.textContent = ""; showError(`Refit refused (${r.status}): ${detail(payload)}`); }
    } catch (e) {
      statusBox.textContent = "";
      showError(`Refit failed: ${e}`);
    } finally {
      button.disabled = false;
    }
  });
  load();
})();
