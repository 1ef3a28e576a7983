// The participant page of `goalassign study serve`: shows the current task, collects the answer,
// posts it to the JSON API. Everything it sends is validated again by the server.
"use strict";

(function () {
  const token = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
  const api = "/api/" + encodeURIComponent(token);
  const $ = (id) => document.getElementById(id);
  let task = null;   // the task JSON
  let seq = [];      // the answer: letters in order (planner: agent 1, 2, ...; agent: most wanted first)
  let sending = false;
  let state = null;  // GET /start: consent, comprehension questions, progress
  let shownAt = null;        // performance.now() at the first paint of the task's picture
  let before = 0;            // response time (ms) spent on this task before a reload
  let answerKey = null;      // the idempotency key of this task's submits (kept across retries and reloads)
  let pending = null;        // the body of a submit that failed, for Retry
  const draftKey = "goalassign-draft:" + token;

  function show(id) {
    for (const s of ["consent", "declined", "intro", "quiz", "work", "feedback", "done", "failure"]) {
      $(s).hidden = s !== id;
    }
  }

  function newKey() {
    const b = new Uint8Array(16);
    crypto.getRandomValues(b);
    return Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
  }

  // The half-typed answer survives a reload: kept in localStorage until the server stores it.
  function saveDraft() {
    if (!task) return;
    const spent = before + (shownAt === null ? 0 : performance.now() - shownAt);
    try {
      localStorage.setItem(draftKey, JSON.stringify({ task: task.task, seq: seq, key: answerKey, spent: spent }));
    } catch (e) { /* storage full or disabled: the answer is still on the page */ }
  }

  function loadDraft(id) {
    try {
      const d = JSON.parse(localStorage.getItem(draftKey) || "null");
      return d && d.task === id ? d : null;
    } catch (e) { return null; }
  }

  function clearDraft() {
    try { localStorage.removeItem(draftKey); } catch (e) { /* nothing kept */ }
  }

  async function post(path, body, headers) {
    return fetch(api + path, {
      method: "POST", headers: Object.assign({ "Content-Type": "application/json" }, headers || {}),
      body: JSON.stringify(body), cache: "no-store",
    });
  }

  function exitLinks(codeId, linkId, code, redirect, what) {
    $(codeId).hidden = !code;
    if (code) {
      $(codeId).textContent = "";
      $(codeId).append(what + ": ");
      const c = document.createElement("strong");
      c.className = "code";
      c.id = codeId + "-value";
      c.textContent = code;
      $(codeId).append(c);
    }
    $(linkId).hidden = !redirect;
    if (redirect) {
      $(linkId).textContent = "";
      const a = document.createElement("a");
      a.href = redirect;
      a.textContent = "Return to the study platform now";
      $(linkId).append("You will be returned to the study platform in a few seconds. ", a);
      setTimeout(() => { location.assign(redirect); }, 3000);
    }
  }

  function showDone(data) {
    task = null;  // nothing left to keep as a draft
    clearDraft();
    setProgress(data.progress);
    exitLinks("completion-code", "completion-link", data.completion_code, data.redirect, "Your completion code");
    $("done-close").hidden = Boolean(data.redirect);
    show("done");
    $("done").querySelector("h2").focus?.();
  }

  function showDeclined(data) {
    task = null;
    clearDraft();
    exitLinks("decline-code", "decline-link", data.decline_code, data.redirect, "Your code");
    show("declined");
  }

  // Where a 403 of the task API sends the participant.
  function route(data) {
    if (data.step === "declined") showDeclined(data);
    else if (data.step === "consent") boot();
    else if (data.step === "comprehension") quiz();
    else fail(data.error || "unexpected answer of the server");
  }

  function fail(text) {
    $("failure-text").textContent = text;
    show("failure");
  }

  async function getTask() {
    const r = await fetch(api + "/task", { cache: "no-store" });
    const data = await r.json();
    if (r.status === 403) return Object.assign(data, { refused: true });
    if (!r.ok) throw new Error(data.error || ("HTTP " + r.status));
    return data;
  }

  function setProgress(p) {
    if (!p || !state) return;
    $("progress").textContent = p.done + " of " + p.total + (state.mode === "planner" ? " worlds answered" : " answers given");
  }

  async function boot() {
    try {
      const r = await fetch(api + "/start", { cache: "no-store" });
      state = await r.json();
      if (!r.ok) throw new Error(state.error || ("HTTP " + r.status));
    } catch (e) { fail(String(e.message || e)); return; }
    if (state.title) { $("title").textContent = state.title; document.title = state.title; }
    setProgress(state.progress);
    if (state.consent_given === false) { showDeclined(state); return; }
    if (state.done) { showDone(state); return; }
    if (state.consent && state.consent_given === null) {
      $("consent-text").innerHTML = state.consent;  // rendered and escaped by the server
      show("consent");
      $("consent-yes").focus();
      return;
    }
    intro(false);
  }

  async function consent(choice) {
    $("consent-error").hidden = true;
    try {
      const r = await post("/consent", { consent: choice });
      const data = await r.json();
      if (!r.ok && r.status !== 409) throw new Error(data.error || ("HTTP " + r.status));
      state.consent_given = choice;
      if (!choice || data.declined) { showDeclined(data); return; }
      intro(false);
    } catch (e) {
      $("consent-error").textContent = "Your choice was not recorded (" + String(e.message || e) +
        "). Check your connection and press the button again.";
      $("consent-error").hidden = false;
    }
  }

  function quiz() {
    const box = $("quiz-questions");
    box.textContent = "";
    state.comprehension.forEach((q, i) => {
      const fs = document.createElement("fieldset");
      const lg = document.createElement("legend");
      lg.textContent = (i + 1) + ". " + q.question;
      fs.appendChild(lg);
      q.options.forEach((o, j) => {
        const label = document.createElement("label");
        const input = document.createElement("input");
        input.type = "radio";
        input.name = "q" + i;
        input.value = String(j);
        input.required = true;
        label.append(input, o);
        fs.appendChild(label);
      });
      box.appendChild(fs);
    });
    $("quiz-error").hidden = true;
    show("quiz");
  }

  async function checkQuiz(ev) {
    ev.preventDefault();
    const answers = state.comprehension.map((_, i) => {
      const c = document.querySelector('input[name="q' + i + '"]:checked');
      return c ? Number(c.value) : -1;
    });
    if (answers.includes(-1)) {
      $("quiz-error").textContent = "Please answer every question.";
      $("quiz-error").hidden = false;
      return;
    }
    try {
      const r = await post("/comprehension", { answers: answers });
      const data = await r.json();
      if (r.status === 403) { route(data); return; }
      if (!r.ok) throw new Error(data.error || ("HTTP " + r.status));
      if (data.passed) { state.comprehension_passed = true; next(); return; }
      intro(true);
    } catch (e) {
      $("quiz-error").textContent = "Your answers were not sent (" + String(e.message || e) + "). Try again.";
      $("quiz-error").hidden = false;
    }
  }

  function begin() {
    if (state.comprehension.length && !state.comprehension_passed) quiz();
    else next();
  }

  function intro(again) {
    const data = state;
    $("intro-again").hidden = !again;
    $("intro-mode").textContent = data.mode === "planner"
      ? "In each world you plan for the whole team: give every agent its own goal (each goal exactly once)."
      : "In each world you play one agent. Rank all goals from most to least wanted. Agents are served in number " +
        "order: agent 1 gets its first choice, then agent 2 gets its best goal not yet taken, and so on.";
    $("intro-practice").textContent = data.practice ? "The first world is a practice world and is not scored." : "";
    if (data.progress && data.progress.done > 0) {
      $("intro-resume").hidden = false;
      $("intro-resume").textContent = "Welcome back: you continue where you stopped.";
    }
    show("intro");
    window.scrollTo(0, 0);
    $("start").focus();
  }

  async function next() {
    let data;
    try { data = await getTask(); } catch (e) { fail(String(e.message || e)); return; }
    if (data.refused) { route(data); return; }
    setProgress(data.progress);
    if (data.done) { showDone(data); return; }
    task = data;
    const draft = loadDraft(task.task);
    seq = draft ? draft.seq.filter((l) => task.letters.includes(l)) : [];
    answerKey = draft && draft.key ? draft.key : newKey();
    before = draft && draft.spent > 0 ? draft.spent : 0;
    pending = null;
    render();
    show("work");
    window.scrollTo(0, 0);
    $("typed").focus({ preventScroll: true });
    document.body.dataset.task = String(task.task);  // which task is on screen (for tests and styling)
  }

  const cell = (o) => "(" + o.row + ", " + o.col + ")";

  function li(text) {
    const el = document.createElement("li");
    el.textContent = text;
    return el;
  }

  function list(title, items) {
    const wrap = document.createElement("div");
    const h = document.createElement("h3");
    h.textContent = title;
    wrap.appendChild(h);
    const ul = document.createElement("ul");
    ul.className = "state-list";
    if (!items.length) ul.appendChild(li("none"));
    for (const t of items) ul.appendChild(li(t));
    wrap.appendChild(ul);
    return wrap;
  }

  function render() {
    const t = task;
    const planner = t.mode === "planner";
    $("practice-note").hidden = !t.practice;
    const where = t.practice ? "Practice world" : "World " + t.world_number + " of " + t.worlds_total;
    $("task-title").textContent = planner ? where
      : where + ", agent " + t.agent + " of " + t.agents.length + ": you are agent " + t.agent +
        " (the agent with the pink ring)";
    const img = $("grid");
    shownAt = null;
    img.onload = () => { requestAnimationFrame(() => { if (shownAt === null) shownAt = performance.now(); }); };
    img.src = t.image;
    img.alt = "Grid of " + t.size + " by " + t.size + " cells with " + t.agents.length + " agents and " +
      t.letters.length + " goals; the same information is listed beside it.";
    $("grid-caption").textContent = "Green border: top, orange: bottom, yellow: left, blue: right. " +
      "Positions are (row, column), row 0 at the bottom, column 0 at the left.";

    const st = $("state");
    st.textContent = "";
    const s = t.state;
    if (planner) {
      st.appendChild(list("Agents", s.agents.map((a) => "Agent " + a.number + " at " + cell(a))));
    } else {
      const me = document.createElement("p");
      me.id = "me";
      me.textContent = "You are agent " + t.agent + " at " + cell(s.position) + ".";
      st.appendChild(me);
      st.appendChild(list("Other agents", s.others.map((a) => "Agent " + a.number + " at " + cell(a))));
    }
    st.appendChild(list("Goals", s.goals.map((g) => g.letter + " at " + cell(g))));
    st.appendChild(list("Obstacles", s.obstacles.length
      ? [s.obstacles.map((o) => "(" + o[0] + ", " + o[1] + ")").join(", ")] : []));

    const dist = $("distances");
    dist.hidden = !t.distances;
    if (t.distances) {
      const table = $("distance-table");
      table.textContent = "";
      const head = table.insertRow();
      const th0 = document.createElement("th");
      th0.textContent = "agent";
      th0.scope = "col";
      head.appendChild(th0);
      for (const l of t.letters) {
        const th = document.createElement("th");
        th.textContent = l;
        th.scope = "col";
        head.appendChild(th);
      }
      for (const a of Object.keys(t.distances)) {
        const row = table.insertRow();
        if (!planner && Number(a) === t.agent) row.className = "me";
        const th = document.createElement("th");
        th.scope = "row";
        th.textContent = !planner && Number(a) === t.agent ? a + " (you)" : a;
        row.appendChild(th);
        for (const l of t.letters) {
          const v = t.distances[a][l];
          row.insertCell().textContent = v === null || v === undefined ? "-" : String(v);
        }
      }
    }

    const dec = $("declared");
    dec.hidden = !t.declared;
    if (t.declared) {
      dec.textContent = "";
      const items = Object.keys(t.declared).map((a) => "Agent " + a + " wants " + t.declared[a] + " most");
      dec.appendChild(list("Choices other agents already submitted", items));
    }

    $("answer-title").textContent = planner ? "Assign a goal to every agent" : "Rank the goals for agent " + t.agent;
    $("answer-help").textContent = planner
      ? "Type one letter per agent: the first letter goes to agent 1, the second to agent 2, and so on. Each goal once."
      : "Type the goals in order of preference, most wanted first. Rank all " + t.letters.length + " goals.";
    $("message").textContent = "";
    $("message").className = "";
    $("submit-error").hidden = true;
    const letters = $("letters");
    letters.textContent = "";
    for (const l of t.letters) {
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = l;
      b.dataset.letter = l;
      b.setAttribute("aria-label", (planner ? "Give goal " : "Rank goal ") + l + " next");
      b.addEventListener("click", () => { add(l); });
      letters.appendChild(b);
    }
    update();
  }

  function add(l) {
    if (!seq.includes(l) && seq.length < task.letters.length) seq.push(l);
    update();
  }

  function move(i, d, focusClass) {
    const j = i + d;
    if (j < 0 || j >= seq.length) return;
    [seq[i], seq[j]] = [seq[j], seq[i]];
    update();
    const btn = $("order").children[j].querySelector("." + focusClass);
    if (btn && !btn.disabled) btn.focus();
  }

  function slotName(i) {
    return task.mode === "planner" ? "Agent " + task.agents[i] : "Choice " + (i + 1);
  }

  function update() {
    const t = task;
    const k = t.letters.length;
    $("typed").value = seq.join("");
    for (const b of $("letters").children) b.disabled = seq.includes(b.dataset.letter);
    const ol = $("order");
    ol.textContent = "";
    for (let i = 0; i < k; i++) {
      const item = document.createElement("li");
      const what = document.createElement("span");
      what.className = "what";
      item.dataset.slot = String(i + 1);
      if (i < seq.length) {
        item.dataset.letter = seq[i];
        what.textContent = slotName(i) + ": " + seq[i];
        item.appendChild(what);
        for (const [label, cls, fn, off] of [
          ["\u2191", "up", () => move(i, -1, "up"), i === 0],
          ["\u2193", "down", () => move(i, 1, "down"), i === seq.length - 1],
          ["\u00d7", "remove", () => { seq.splice(i, 1); update(); $("typed").focus(); }, false]]) {
          const b = document.createElement("button");
          b.type = "button";
          b.className = cls;
          b.textContent = label;
          b.disabled = off;
          b.setAttribute("aria-label", (cls === "remove" ? "Remove " : "Move " + cls + " ") + seq[i]);
          b.addEventListener("click", fn);
          item.appendChild(b);
        }
      } else {
        item.className = "empty";
        what.textContent = slotName(i) + ": \u2014";
        item.appendChild(what);
      }
      ol.appendChild(item);
    }
    const complete = seq.length === k;
    $("submit").disabled = !complete || sending;
    if (!complete && $("message").className !== "error") {
      $("message").textContent = (k - seq.length) + " of " + k + " still to place.";
      $("message").className = "";
    } else if (complete) {
      $("message").textContent = "Every goal is placed: press Submit (or Enter).";
      $("message").className = "";
    }
    saveDraft();
  }

  function typed() {
    const raw = $("typed").value.toUpperCase();
    const out = [];
    let bad = "";
    for (const ch of raw) {
      if (!/[A-Z]/.test(ch)) continue;
      if (!task.letters.includes(ch)) { bad = ch; continue; }
      if (!out.includes(ch)) out.push(ch);
    }
    seq = out.slice(0, task.letters.length);
    update();
    if (bad) {
      $("message").textContent = "There is no goal " + bad + " in this world (goals: " + task.letters.join(", ") + ").";
      $("message").className = "error";
    }
  }

  function submitError(text) {
    $("submit-error-text").textContent = text;
    $("submit-error").hidden = false;
    $("retry-submit").focus();
  }

  function showFeedback(f) {
    $("feedback-text").textContent = "Your answer: the last agent arrived after " + f.makespan +
      " steps. Best possible in this world: " + f.best + " steps.";
    show("feedback");
    $("feedback-next").focus();
  }

  // Sends `body` (a retry sends the same body with the same idempotency key: the server stores it once).
  async function send(body) {
    sending = true;
    $("submit").disabled = true;
    $("retry-submit").disabled = true;
    pending = body;
    let r, data;
    try {
      r = await post("/answer", body, { "Idempotency-Key": answerKey });
      data = await r.json().catch(() => ({}));
    } catch (e) {
      r = null;
    }
    sending = false;
    $("retry-submit").disabled = false;
    if (r && r.status === 200 && data.ok) {
      pending = null;
      clearDraft();
      $("submit-error").hidden = true;
      if (data.feedback) { showFeedback(data.feedback); return; }
      next();
      return;
    }
    update();
    if (r === null) {
      submitError("Your answer was NOT saved: the server could not be reached. Check your internet connection, " +
        "then press Retry. Your answer stays on this page.");
    } else if (r.status === 409) {
      submitError("The server already has an answer for this world, so this one was not stored. " +
        "Press Retry to go on to your next task.");
      pending = "next";
    } else if (r.status === 403) {
      route(data);
    } else if (r.status === 400) {
      submitError("Your answer was NOT saved: " + (data.error || "the server refused it") +
        ". Change your answer and press Submit again.");
      pending = null;
    } else {
      submitError("Your answer was NOT saved: the server answered with an error (HTTP " + r.status + "). " +
        "Wait a moment, then press Retry. Your answer stays on this page.");
    }
  }

  function retry() {
    if (sending) return;
    if (pending === "next") { next(); return; }
    if (pending) send(pending);
    else submit(null);
  }

  async function submit(ev) {
    if (ev) ev.preventDefault();
    const t = task;
    if (!t || sending) return;
    if (seq.length !== t.letters.length) {
      $("message").textContent = "Place every goal before submitting.";
      $("message").className = "error";
      return;
    }
    const body = { task: t.task };
    if (t.mode === "planner") {
      body.assignment = {};
      t.agents.forEach((a, i) => { body.assignment[String(a)] = seq[i]; });
    } else {
      body.ranking = seq.slice();
    }
    body.client_ms = shownAt === null ? null : Math.round(before + performance.now() - shownAt);
    await send(body);
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("start").addEventListener("click", begin);
    $("retry").addEventListener("click", boot);
    $("consent-yes").addEventListener("click", () => consent(true));
    $("consent-no").addEventListener("click", () => consent(false));
    $("quiz-form").addEventListener("submit", checkQuiz);
    $("feedback-next").addEventListener("click", next);
    $("retry-submit").addEventListener("click", retry);
    window.addEventListener("pagehide", saveDraft);
    $("typed").addEventListener("input", typed);
    $("clear").addEventListener("click", () => { seq = []; update(); $("typed").focus(); });
    $("answer").addEventListener("submit", submit);
    boot();
  });
})();
