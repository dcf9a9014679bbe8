// The analysis page: which heatmap kinds are open (a closed kind's figures are fetched when its
// panel opens), and each figure's PNG download, rendered here from the figure's own SVG (the same
// file as its SVG download) onto a canvas at the stated size: the SVG's width and height times
// the chosen scale.

const scaleSelect = document.getElementById("png-scale");

function scale() {
  return Number(scaleSelect ? scaleSelect.value : 3) || 3;
}

function svgOf(name) {
  return document.querySelector(`figure[data-figure="${CSS.escape(name)}"] svg`);
}

function pngSize(svg) {
  return [Number(svg.getAttribute("width")) * scale(), Number(svg.getAttribute("height")) * scale()];
}

// A figure not in the page yet: its SVG from the server (the same file as the SVG download),
// parsed as SVG and put in place of the note.
async function ensureFigure(figure) {
  if (!figure.dataset.lazy || figure.querySelector("svg")) return;
  if (!figure.loading) {
    figure.loading = (async () => {
      const resp = await fetch(figure.dataset.lazy, { credentials: "same-origin" });
      if (!resp.ok) throw new Error(`the server answered ${resp.status}`);
      const doc = new DOMParser().parseFromString(await resp.text(), "image/svg+xml");
      const svg = document.importNode(doc.documentElement, true);
      if (svg.localName !== "svg") throw new Error("not an SVG");
      const note = figure.querySelector(".lazy-note");
      if (note) note.replaceWith(svg);
      else figure.prepend(svg);
      labelButtons();
    })().catch((err) => {
      figure.loading = null;
      const note = figure.querySelector(".lazy-note");
      if (note) note.textContent = `Could not load the figure (${err.message}).`;
    });
  }
  await figure.loading;
}

function loadOpen(details) {
  if (!details.open) return;
  for (const figure of details.querySelectorAll("figure[data-lazy]")) ensureFigure(figure);
}

function labelButtons() {
  for (const button of document.querySelectorAll("button.png[data-png]")) {
    const svg = svgOf(button.dataset.png);
    if (!svg) continue;
    const [w, h] = pngSize(svg);
    button.textContent = `PNG ${w}×${h}`;
    button.title = `a ${w} × ${h} px PNG (${scale()}× the SVG)`;
  }
}

export async function pngBlob(svg, factor) {
  const w = Number(svg.getAttribute("width"));
  const h = Number(svg.getAttribute("height"));
  const text = new XMLSerializer().serializeToString(svg);
  const img = new Image(w * factor, h * factor);
  img.src = `data:image/svg+xml;charset=utf-8,${encodeURIComponent(text)}`;
  await img.decode();
  const canvas = document.createElement("canvas");
  canvas.width = w * factor;
  canvas.height = h * factor;
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "#ffffff";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
  return new Promise((resolve, reject) => {
    canvas.toBlob((blob) => (blob ? resolve(blob) : reject(new Error("the canvas gave no PNG"))), "image/png");
  });
}

document.addEventListener("click", async (event) => {
  const button = event.target.closest("button.png[data-png]");
  if (!button) return;
  const name = button.dataset.png;
  const figure = button.closest("figure");
  if (figure) await ensureFigure(figure);
  const svg = svgOf(name);
  if (!svg) return;
  try {
    const blob = await pngBlob(svg, scale());
    const link = document.createElement("a");
    link.href = URL.createObjectURL(blob);
    link.download = `${name}.png`;
    document.body.appendChild(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 60_000);
  } catch (err) {
    button.textContent = `PNG failed: ${err.message}`;
  }
});

// "Show" checkboxes open or close every maze's panel of that kind.
for (const box of document.querySelectorAll("[data-testid=kind-switch] input[data-kind]")) {
  box.addEventListener("change", () => {
    for (const d of document.querySelectorAll(`details.kind[data-kind="${box.dataset.kind}"]`)) d.open = box.checked;
  });
}

for (const details of document.querySelectorAll("details.kind")) {
  details.addEventListener("toggle", () => loadOpen(details));
  loadOpen(details);
}

if (scaleSelect) scaleSelect.addEventListener("change", labelButtons);
labelButtons();
