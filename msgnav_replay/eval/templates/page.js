// What a page draws from its data, so that a page weighs its text: each call's strip of images, and the
// maps' many markers.

// Each call's strip names its images "N:I": Image N of its prompt is the run image whose hash is entry I of
// the page's table, "-" one the run did not store. Those in data-images are drawn as thumbnails linked to
// the full image, those in data-more as links behind a click.
const imageTable = document.getElementById("page-images");
const pageImages = imageTable ? JSON.parse(imageTable.textContent) : null;
function address(kind, entry) {
  return pageImages[kind].replace("{}", pageImages.hashes[Number(entry)]);
}
function figure(item, drawn) {
  const [number, entry] = item.split(":");
  const box = document.createElement("figure");
  box.className = "key";
  if (entry === "-") {
    const missing = document.createElement("span");
    missing.className = "missing";
    missing.textContent = "not stored";
    box.append(missing);
  } else {
    const link = document.createElement("a");
    link.href = address("full", entry);
    if (drawn) {
      const image = document.createElement("img");
      image.loading = "lazy";
      image.alt = "";
      image.src = address("thumbnail", entry);
      link.append(image);
    } else {
      link.textContent = "open";
    }
    box.append(link);
  }
  const caption = document.createElement("figcaption");
  caption.textContent = "Image " + number;
  box.append(caption);
  return box;
}
for (const strip of document.querySelectorAll(".strip")) {
  const items = (name) => (strip.dataset[name] || "").split(" ").filter(Boolean);
  strip.append(...items("images").map((item) => figure(item, true)));
  const more = items("more");
  if (more.length) {
    const details = document.createElement("details");
    const summary = document.createElement("summary");
    details.className = "more";
    summary.textContent = more.length + " more";
    details.append(summary, ...more.map((item) => figure(item, false)));
    strip.append(details);
  }
}

// A map's marker group holds its markers as JSON in data-marks, sized in the map's unit (data-unit, 1 % of
// the map), each named by its tooltip and drawn under the group's own elements (the target stars, the chosen
// target's ring). "frontiers" [x, z, chosen, title]: diamonds, filled when chosen. "objects" [id, x, z,
// category]: grey dots. "vvd" [x, z, score, colour, snapped, chosen]: dots coloured by visibility score,
// the chosen one larger and outlined.
const SVG_NS = "http://www.w3.org/2000/svg";
function marker(tag, attributes, title) {
  const element = document.createElementNS(SVG_NS, tag);
  for (const [name, value] of Object.entries(attributes)) element.setAttribute(name, String(value));
  const tooltip = document.createElementNS(SVG_NS, "title");
  tooltip.textContent = title;
  element.append(tooltip);
  return element;
}
const markers = {
  frontiers: ([x, z, chosen, title], unit) => {
    const r = unit * 1.414;
    const d = `M${x},${z - r}l${r},${r} ${-r},${r} ${-r},${-r}z`;
    return marker("path", { d, fill: chosen ? "#8e44ad" : "none" }, title);
  },
  objects: ([id, x, z, category], unit) =>
    marker("circle", { cx: x, cy: z, r: unit * 1.1 }, `object ${id}: ${category}`),
  vvd: ([x, z, score, colour, snapped, chosen], unit) =>
    marker(
      "circle",
      { cx: x, cy: z, r: unit * (chosen ? 1.5 : 0.9), fill: colour, ...(chosen ? { stroke: "#000" } : {}) },
      `visibility ${score.toFixed(2)}${snapped ? " (moved to the nav map)" : ""}${chosen ? " (chosen)" : ""}`,
    ),
};
for (const group of document.querySelectorAll("[data-marks]")) {
  const unit = Number(group.dataset.unit);
  group.prepend(...JSON.parse(group.dataset.marks).map((mark) => markers[group.dataset.kind](mark, unit)));
}
