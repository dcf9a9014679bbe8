// The information and form screens. Each one draws itself into root and resolves with what the
// participant gave. Text goes in through textContent; the *_html texts of the study config are the
// researcher's own trusted content (docs/timing.md, "Trusted HTML") and are the only innerHTML.

import { clear, element } from "./render.js";
import { waitForContinue } from "./input.js";

function setTrustedHtml(el, html) {
  // Researcher-authored HTML from the study config (never participant data).
  el.innerHTML = html ?? "";
  return el;
}

function escapeText(text) {
  const span = document.createElement("span");
  span.textContent = text;
  return span.innerHTML;
}

function continueButton(label = "Continue") {
  return element("button", {
    className: "primary",
    text: label,
    testid: "continue",
    attrs: { type: "button" },
  });
}

function screen(root, name, children) {
  clear(root);
  const section = element("section", { className: `screen screen-${name}` }, children);
  section.dataset.screen = name;
  root.appendChild(section);
  return section;
}

export async function infoScreen(root, { name, html, heading, note }) {
  const button = continueButton();
  screen(root, name, [
    heading ? element("h1", { text: heading }) : null,
    setTrustedHtml(element("div", { className: "trusted" }), html),
    note ? element("p", { className: "note", text: note }) : null,
    element("p", { className: "actions" }, [button, element("span", { className: "hint", text: " or press Enter" })]),
  ]);
  button.focus();
  await waitForContinue(button);
}

// Resolves "agree" or "decline". The agree button has focus, so Enter agrees.
export function consentScreen(root, { html, contactHtml, ethicsHtml, withdrawHtml }) {
  const accept = element("button", {
    className: "primary",
    text: "I agree to take part",
    testid: "consent-accept",
    attrs: { type: "button" },
  });
  const decline = element("button", {
    className: "secondary",
    text: "No, I do not agree",
    testid: "consent-decline",
    attrs: { type: "button" },
  });
  const part = (className, content) => (content ? setTrustedHtml(element("div", { className: `trusted ${className}` }), content) : null);
  screen(root, "consent", [
    setTrustedHtml(element("div", { className: "trusted" }), html),
    part("consent-contact", contactHtml),
    part("consent-ethics", ethicsHtml),
    part("consent-withdraw", withdrawHtml),
    element("p", { className: "actions" }, [accept, element("span", { text: " " }), decline]),
  ]);
  accept.focus();
  return new Promise((resolve) => {
    accept.addEventListener("click", () => resolve("agree"), { once: true });
    decline.addEventListener("click", () => resolve("decline"), { once: true });
  });
}

export function declinedScreen(root, { html }) {
  screen(root, "declined", [setTrustedHtml(element("div", { className: "trusted", testid: "declined" }), html)]);
}

// The device check before consent: what is missing, updated live (the window's size).
export function deviceScreen(root, { problems }) {
  const list = element("ul", { className: "device-problems", testid: "device-problems" });
  for (const problem of problems) list.appendChild(element("li", { text: problem.text, attrs: { "data-problem": problem.kind } }));
  screen(root, "device", [
    element("h1", { text: "Before you start" }),
    element("p", { text: "This study needs a computer with a keyboard and a large enough window:" }),
    list,
  ]);
}

// "{color}" and "{marker}" in a researcher's text, filled in (escaped) for one robot.
export function fillRobot(html, colorName, marker) {
  return (html ?? "").split("{color}").join(escapeText(colorName)).split("{marker}").join(escapeText(marker ?? ""));
}

function robotBadge(colorCss, marker) {
  const swatch = element("span", { className: "swatch", text: marker ?? "", attrs: { "aria-hidden": "true" } });
  swatch.style.setProperty("--robot-color", colorCss);
  return swatch;
}

export function blockIntroScreen(root, { html, colorName, colorCss, marker, block, blocks }) {
  const button = continueButton();
  screen(root, "block-intro", [
    element("h1", {}, [robotBadge(colorCss, marker), element("span", { text: ` Robot ${block} of ${blocks}` })]),
    setTrustedHtml(element("div", { className: "trusted" }), fillRobot(html, colorName, marker)),
    element("p", { className: "actions" }, [button, element("span", { className: "hint", text: " or press Enter" })]),
  ]);
  button.focus();
  return waitForContinue(button);
}

function likertItem(item, labels) {
  const fieldset = element("fieldset", { className: "likert" }, [
    element("legend", { text: item.text }),
  ]);
  const row = element("div", { className: "likert-row" });
  labels.forEach((label, index) => {
    const value = String(index + 1);
    const id = `q-${item.name}-${value}`;
    const input = element("input", {
      attrs: { type: "radio", name: item.name, value, id, required: "" },
    });
    row.appendChild(
      element("label", { className: "likert-option", attrs: { for: id } }, [
        input,
        element("span", { className: "likert-value", text: value }),
        element("span", { className: "likert-label", text: label }),
      ]),
    );
  });
  fieldset.appendChild(row);
  return fieldset;
}

// Marks the fields with a problem and brings the first into view (a screen may be taller than
// a small window); the message is announced through role=alert.
function showProblems(error, fields, text) {
  for (const el of error.closest("form").querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  for (const field of fields) field.setAttribute("aria-invalid", "true");
  error.textContent = text;
  error.hidden = false;
  const first = fields[0] ?? error;
  first.scrollIntoView({ block: "center" });
  const focusable = first.matches("input, select, textarea") ? first : first.querySelector("input, select, textarea");
  if (focusable) focusable.focus({ preventScroll: true });
}

// The screen's heading takes focus (not tabbable), so the first Tab goes into the form.
function focusStart(section) {
  const start = section.querySelector("h1, .trusted") ?? section;
  start.setAttribute("tabindex", "-1");
  start.focus({ preventScroll: true });
}

export function questionnaireScreen(root, { items, labels, introHtml, colorName, colorCss, marker }) {
  const form = element("form", { className: "questionnaire", attrs: { novalidate: "" } });
  form.appendChild(
    element("div", { className: "robot-intro" }, [
      robotBadge(colorCss, marker),
      setTrustedHtml(element("div", { className: "trusted" }), fillRobot(introHtml, colorName, marker)),
    ]),
  );
  for (const item of items) form.appendChild(likertItem(item, labels));
  const error = element("p", { className: "error", testid: "form-error", attrs: { role: "alert" } });
  error.hidden = true;
  form.appendChild(error);
  form.appendChild(element("button", { className: "primary", text: "Submit", testid: "submit", attrs: { type: "submit" } }));
  const section = screen(root, "questionnaire", [form]);
  focusStart(section);

  return new Promise((resolve) => {
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const answers = {};
      const missing = [];
      for (const item of items) {
        const checked = form.querySelector(`input[name="${item.name}"]:checked`);
        if (checked) answers[item.name] = Number(checked.value);
        else missing.push(form.querySelector(`input[name="${item.name}"]`).closest("fieldset"));
      }
      if (missing.length) {
        showProblems(error, missing, `Please answer every statement (${missing.length} left).`);
        return;
      }
      resolve(answers);
    });
  });
}

function rankingSelects(kind, colors, markers, headingText) {
  const fieldset = element("fieldset", { className: "ranking" }, [element("legend", { text: headingText })]);
  const row = element("div", { className: "ranking-row" });
  for (let rank = 1; rank <= colors.length; rank += 1) {
    const id = `rank-${kind}-${rank}`;
    const select = element("select", { attrs: { name: `rank_${kind}_${rank}`, id, required: "" } });
    select.appendChild(element("option", { text: "choose", attrs: { value: "" } }));
    for (const color of colors) {
      const marker = markers[color] ? `${markers[color]} ` : "";
      select.appendChild(element("option", { text: `${marker}${color} robot`, attrs: { value: color } }));
    }
    row.appendChild(element("span", { className: "rank" }, [element("label", { text: `${rank}. `, attrs: { for: id } }), select]));
  }
  fieldset.appendChild(row);
  return fieldset;
}

export function isPermutation(values, colors) {
  return values.length === colors.length && new Set(values).size === colors.length && values.every((v) => colors.includes(v));
}

export function finalScreen(root, { genders, colors, markers, introHtml, ageMin, ageMax, selfDescribeValue, rankAnticipationPrompt, rankLogicPrompt }) {
  const form = element("form", { className: "final", attrs: { novalidate: "" } });
  if (introHtml) form.appendChild(setTrustedHtml(element("div", { className: "trusted" }), introHtml));
  const age = element("input", {
    testid: "age",
    attrs: { type: "number", name: "age", id: "age", min: String(ageMin), max: String(ageMax), step: "1", inputmode: "numeric" },
  });
  const declined = element("input", { testid: "age-declined", attrs: { type: "checkbox", name: "age_declined", id: "age-declined" } });
  declined.addEventListener("change", () => {
    age.disabled = declined.checked;
  });
  form.appendChild(element("p", {}, [element("label", { text: "Age (years) ", attrs: { for: "age" } }), age]));
  form.appendChild(element("p", {}, [declined, element("label", { text: " I prefer not to say my age", attrs: { for: "age-declined" } })]));

  const gender = element("select", { testid: "gender", attrs: { name: "gender", id: "gender", required: "" } });
  gender.appendChild(element("option", { text: "choose", attrs: { value: "" } }));
  for (const g of genders) gender.appendChild(element("option", { text: g.label, attrs: { value: g.value } }));
  const selfDescription = element("input", { attrs: { type: "text", name: "gender_self_description", id: "gender-self", maxlength: "200" } });
  const selfRow = element("p", {}, [element("label", { text: "Self-description (optional) ", attrs: { for: "gender-self" } }), selfDescription]);
  selfRow.hidden = true;
  gender.addEventListener("change", () => {
    selfRow.hidden = !selfDescribeValue || gender.value !== selfDescribeValue;
  });
  form.appendChild(element("p", {}, [element("label", { text: "Gender ", attrs: { for: "gender" } }), gender]));
  form.appendChild(selfRow);

  // With one robot there is nothing to rank: its one-item rankings are sent as they are.
  const ranked = colors.length > 1;
  if (ranked) {
    form.appendChild(rankingSelects("anticipation", colors, markers, rankAnticipationPrompt));
    form.appendChild(rankingSelects("logic", colors, markers, rankLogicPrompt));
  }
  const comments = element("textarea", { attrs: { name: "comments", id: "comments", maxlength: "2000", rows: "3" } });
  form.appendChild(element("p", {}, [element("label", { text: "Comments (optional) ", attrs: { for: "comments" } }), comments]));
  const error = element("p", { className: "error", testid: "form-error", attrs: { role: "alert" } });
  error.hidden = true;
  form.appendChild(error);
  form.appendChild(element("button", { className: "primary", text: "Submit", testid: "submit", attrs: { type: "submit" } }));
  const section = screen(root, "final", [form]);
  focusStart(section);

  return new Promise((resolve) => {
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const problems = [];
      const fields = [];
      let ageValue = null;
      if (!declined.checked) {
        ageValue = Number(age.value);
        if (age.value.trim() === "" || !Number.isInteger(ageValue) || ageValue < ageMin || ageValue > ageMax) {
          problems.push(`an age between ${ageMin} and ${ageMax} (or tick “prefer not to say”)`);
          fields.push(age);
        }
      }
      if (!gender.value) {
        problems.push("a gender option");
        fields.push(gender);
      }
      const rank = (kind) => (ranked ? colors.map((_, i) => form.querySelector(`select[name="rank_${kind}_${i + 1}"]`).value) : [...colors]);
      const rankAnticipation = rank("anticipation");
      const rankLogic = rank("logic");
      if (!isPermutation(rankAnticipation, colors)) {
        problems.push("each robot exactly once in the first ranking");
        fields.push(form.querySelector("select[name=rank_anticipation_1]").closest("fieldset"));
      }
      if (!isPermutation(rankLogic, colors)) {
        problems.push("each robot exactly once in the second ranking");
        fields.push(form.querySelector("select[name=rank_logic_1]").closest("fieldset"));
      }
      if (problems.length) {
        showProblems(error, fields, `Please give ${problems.join("; ")}.`);
        return;
      }
      const answers = {
        age: declined.checked ? null : ageValue,
        age_declined: declined.checked,
        gender: gender.value,
        rank_anticipation: rankAnticipation,
        rank_logic: rankLogic,
      };
      if (!selfRow.hidden && selfDescription.value.trim()) answers.gender_self_description = selfDescription.value.trim();
      if (comments.value.trim()) answers.comments = comments.value.trim();
      resolve(answers);
    });
  });
}

export function waitingScreen(root, { text }) {
  screen(root, "waiting", [element("p", { className: "waiting", testid: "waiting", text })]);
}

export function completionScreen(root, { html, code, redirectUrl }) {
  const children = [
    setTrustedHtml(element("div", { className: "trusted" }), html),
    element("p", { text: "Your completion code is:" }),
    element("p", { className: "completion-code", testid: "complete", text: code }),
  ];
  if (redirectUrl) {
    children.push(element("p", {}, [
      element("span", { text: "You will be sent back in a few seconds, or " }),
      element("a", { text: "continue now", attrs: { href: redirectUrl }, testid: "redirect" }),
      element("span", { text: "." }),
    ]));
  }
  screen(root, "complete", children);
}

export function errorScreen(root, { text }) {
  screen(root, "error", [element("p", { className: "error", testid: "error", attrs: { role: "alert" }, text })]);
}
