// A slider that flips between prepared pictures (wof_teach.viz.ImageSlider; e.g. one render per
// subdivision level in "Geometric priors"). The base64 PNGs travel with the widget, so it needs no
// kernel.
function render({ model, el }) {
  const images = model.get("images"), labels = model.get("labels");
  const slider = Object.assign(document.createElement("input"),
    { type: "range", min: 0, max: images.length - 1, step: 1, value: model.get("index") });
  slider.setAttribute("aria-label", model.get("name"));
  const label = document.createElement("span");
  label.style.marginLeft = "1em"; label.style.fontFamily = "monospace";
  const img = document.createElement("img");
  img.style.display = "block"; img.style.maxWidth = "100%";
  const show = () => { const i = Number(slider.value);
    img.src = "data:image/png;base64," + images[i]; label.textContent = labels[i];
    img.alt = `${model.get("name")}: ${labels[i]}`; };   // what the picture shows, for screen readers
  slider.addEventListener("input", () => { model.set("index", Number(slider.value));
    model.save_changes(); show(); });
  el.classList.add("wof-image-slider");
  const bar = document.createElement("div");
  bar.append(model.get("name") + " ", slider, label);
  el.append(bar, img);
  show();
}
export default { render };
