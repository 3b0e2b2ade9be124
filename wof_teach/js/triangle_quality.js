// A triangle whose corners the reader drags, with its quality read out live (chapter
// "Measuring a segmentation"). `quality` follows wof_teach.metrics.quality: the smallest
// interior angle, Verdict's aspect ratio l_max (l_a + l_b + l_c) / (4 sqrt(3) area) and the
// scaled Jacobian (2 / sqrt(3)) min_i sin(angle_i); tests/test_viz.py checks it against the library.
const SVG = "http://www.w3.org/2000/svg";
const WIDTH = 360, HEIGHT = 260;

export function quality(p) {
  const angles = [0, 1, 2].map((i) => {
    const a = p[i], b = p[(i + 1) % 3], c = p[(i + 2) % 3];
    const u = [b[0] - a[0], b[1] - a[1]], v = [c[0] - a[0], c[1] - a[1]];
    return Math.atan2(Math.abs(u[0] * v[1] - u[1] * v[0]), u[0] * v[0] + u[1] * v[1]);
  });
  const sides = [0, 1, 2].map((i) => Math.hypot(p[(i + 1) % 3][0] - p[i][0], p[(i + 1) % 3][1] - p[i][1]));
  const area = 0.5 * Math.abs((p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]));
  const perimeter = sides[0] + sides[1] + sides[2];
  return {
    minAngleDeg: (Math.min(...angles) * 180) / Math.PI,
    aspectRatio: area > 0 ? (Math.max(...sides) * perimeter) / (4 * Math.sqrt(3) * area) : Infinity,
    scaledJacobian: (2 / Math.sqrt(3)) * Math.min(...angles.map(Math.sin)),
  };
}

function render({ model, el }) {
  const svg = document.createElementNS(SVG, "svg");
  svg.setAttribute("viewBox", `0 0 ${WIDTH} ${HEIGHT}`);
  svg.setAttribute("width", WIDTH);
  svg.setAttribute("height", HEIGHT);
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", "a triangle: drag its red corners");
  svg.style.background = "#f6f6f6";
  svg.style.touchAction = "none";
  const face = document.createElementNS(SVG, "polygon");
  face.setAttribute("fill", "#cfe3f7");
  face.setAttribute("stroke", "#2b5d8a");
  face.setAttribute("stroke-width", "2");
  svg.append(face);
  const handles = [0, 1, 2].map((i) => {
    const h = document.createElementNS(SVG, "circle");
    h.setAttribute("r", "9");
    h.setAttribute("fill", "#d9534f");
    h.style.cursor = "grab";
    svg.append(h);
    return h;
  });
  const readout = document.createElement("pre");
  readout.className = "wof-triangle-readout";
  let corners = model.get("corners").map((c) => c.slice());
  const draw = () => {
    face.setAttribute("points", corners.map((c) => c.join(",")).join(" "));
    handles.forEach((h, i) => { h.setAttribute("cx", corners[i][0]); h.setAttribute("cy", corners[i][1]); });
    const q = quality(corners);
    const ar = Number.isFinite(q.aspectRatio) ? q.aspectRatio.toFixed(3) : "inf (degenerate)";
    readout.textContent = `minimum angle ${q.minAngleDeg.toFixed(1)} deg   aspect ratio ${ar}   ` +
      `scaled Jacobian ${q.scaledJacobian.toFixed(3)}`;
  };
  let dragging = null;
  const toSvg = (ev) => {
    const box = svg.getBoundingClientRect();
    const x = ((ev.clientX - box.left) * WIDTH) / box.width, y = ((ev.clientY - box.top) * HEIGHT) / box.height;
    return [Math.min(WIDTH, Math.max(0, x)), Math.min(HEIGHT, Math.max(0, y))];
  };
  handles.forEach((h, i) => h.addEventListener("pointerdown", (ev) => {
    dragging = i;
    svg.setPointerCapture(ev.pointerId);
  }));
  svg.addEventListener("pointermove", (ev) => {
    if (dragging === null) return;
    corners[dragging] = toSvg(ev);
    draw();
  });
  const release = () => {
    if (dragging === null) return;
    dragging = null;
    model.set("corners", corners.map((c) => c.slice()));
    model.save_changes();
  };
  svg.addEventListener("pointerup", release);
  svg.addEventListener("pointercancel", release);
  model.on("change:corners", () => { corners = model.get("corners").map((c) => c.slice()); draw(); });
  el.classList.add("wof-triangle");
  el.append(svg, readout);
  draw();
}

export default { render };
