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

export function consentScreen(root, { html }) {
  const accept = element("button", {
    className: "primary",
    text: "I agree to take part",
    testid: "consent-accept",
    attrs: { type: "button" },
  });
  screen(root, "consent", [
    setTrustedHtml(element("div", { className: "trusted" }), html),
    element("p", { className: "actions" }, [accept]),
  ]);
  return new Promise((resolve) => accept.addEventListener("click", () => resolve(), { once: true }));
}

export function blockIntroScreen(root, { html, colorName, colorCss, block, blocks }) {
  const filled = (html ?? "").split("{color}").join(escapeText(colorName));
  const swatch = element("span", { className: "swatch", attrs: { "aria-hidden": "true" } });
  swatch.style.setProperty("--robot-color", colorCss);
  const button = continueButton();
  screen(root, "block-intro", [
    element("h1", { text: `Part ${block} of ${blocks}` }),
    element("p", { className: "robot-intro" }, [
      swatch,
      element("span", { text: ` This robot is ${colorName}. Its behaviour is not the same as the previous robots'.` }),
    ]),
    setTrustedHtml(element("div", { className: "trusted" }), filled),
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

export function questionnaireScreen(root, { items, labels, colorName, colorCss }) {
  const form = element("form", { className: "questionnaire", attrs: { novalidate: "" } });
  const swatch = element("span", { className: "swatch", attrs: { "aria-hidden": "true" } });
  swatch.style.setProperty("--robot-color", colorCss);
  form.appendChild(element("p", { className: "robot-intro" }, [swatch, element("span", { text: ` About the ${colorName} robot:` })]));
  for (const item of items) form.appendChild(likertItem(item, labels));
  const error = element("p", { className: "error", testid: "form-error", attrs: { role: "alert" } });
  error.hidden = true;
  form.appendChild(error);
  form.appendChild(element("button", { className: "primary", text: "Submit", testid: "submit", attrs: { type: "submit" } }));
  screen(root, "questionnaire", [element("h1", { text: "Your impressions" }), form]);

  return new Promise((resolve) => {
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const answers = {};
      const missing = [];
      for (const item of items) {
        const checked = form.querySelector(`input[name="${item.name}"]:checked`);
        if (checked) answers[item.name] = Number(checked.value);
        else missing.push(item.text);
      }
      if (missing.length) {
        error.textContent = `Please answer every statement (${missing.length} left).`;
        error.hidden = false;
        return;
      }
      resolve(answers);
    });
  });
}

function rankingSelects(kind, colors, headingText, firstLabel, lastLabel) {
  const fieldset = element("fieldset", { className: "ranking" }, [element("legend", { text: headingText })]);
  for (let rank = 1; rank <= colors.length; rank += 1) {
    const id = `rank-${kind}-${rank}`;
    const select = element("select", { attrs: { name: `rank_${kind}_${rank}`, id, required: "" } });
    select.appendChild(element("option", { text: "choose a robot", attrs: { value: "" } }));
    for (const color of colors) select.appendChild(element("option", { text: `${color} robot`, attrs: { value: color } }));
    let label = `${rank}.`;
    if (rank === 1) label += ` ${firstLabel}`;
    if (rank === colors.length) label += ` ${lastLabel}`;
    fieldset.appendChild(element("p", {}, [element("label", { text: `${label} `, attrs: { for: id } }), select]));
  }
  return fieldset;
}

export function isPermutation(values, colors) {
  return values.length === colors.length && new Set(values).size === colors.length && values.every((v) => colors.includes(v));
}

export function finalScreen(root, { genders, colors }) {
  const form = element("form", { className: "final", attrs: { novalidate: "" } });
  const age = element("input", {
    testid: "age",
    attrs: { type: "number", name: "age", id: "age", min: "18", max: "120", step: "1", inputmode: "numeric" },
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
    selfRow.hidden = !/self/.test(gender.value);
  });
  form.appendChild(element("p", {}, [element("label", { text: "Gender ", attrs: { for: "gender" } }), gender]));
  form.appendChild(selfRow);

  // With one robot there is nothing to rank: its one-item rankings are sent as they are.
  const ranked = colors.length > 1;
  if (ranked) {
    form.appendChild(rankingSelects("anticipation", colors, "Rank the robots from easiest to most difficult to anticipate", "(easiest)", "(most difficult)"));
    form.appendChild(rankingSelects("logic", colors, "Rank the robots from most logical to most unexpected", "(most logical)", "(most unexpected)"));
  }
  const comments = element("textarea", { attrs: { name: "comments", id: "comments", maxlength: "2000", rows: "3" } });
  form.appendChild(element("p", {}, [element("label", { text: "Comments (optional) ", attrs: { for: "comments" } }), comments]));
  const error = element("p", { className: "error", testid: "form-error", attrs: { role: "alert" } });
  error.hidden = true;
  form.appendChild(error);
  form.appendChild(element("button", { className: "primary", text: "Submit", testid: "submit", attrs: { type: "submit" } }));
  screen(root, "final", [element("h1", { text: "About you" }), form]);

  return new Promise((resolve) => {
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const problems = [];
      let ageValue = null;
      if (!declined.checked) {
        ageValue = Number(age.value);
        if (age.value.trim() === "" || !Number.isInteger(ageValue) || ageValue < 18 || ageValue > 120) {
          problems.push("an age between 18 and 120 (or tick “prefer not to say”)");
        }
      }
      if (!gender.value) problems.push("a gender option");
      const rank = (kind) => (ranked ? colors.map((_, i) => form.querySelector(`select[name="rank_${kind}_${i + 1}"]`).value) : [...colors]);
      const rankAnticipation = rank("anticipation");
      const rankLogic = rank("logic");
      if (!isPermutation(rankAnticipation, colors)) problems.push("each robot exactly once in the first ranking");
      if (!isPermutation(rankLogic, colors)) problems.push("each robot exactly once in the second ranking");
      if (problems.length) {
        error.textContent = `Please give ${problems.join("; ")}.`;
        error.hidden = false;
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

export function completionScreen(root, { code, redirectUrl }) {
  const children = [
    element("h1", { text: "Thank you!" }),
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
