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

  function show(id) {
    for (const s of ["intro", "work", "done", "failure"]) $(s).hidden = s !== id;
  }

  function fail(text) {
    $("failure-text").textContent = text;
    show("failure");
  }

  async function getTask(peek) {
    const r = await fetch(api + "/task" + (peek ? "?peek=1" : ""), { cache: "no-store" });
    const data = await r.json();
    if (!r.ok) throw new Error(data.error || ("HTTP " + r.status));
    return data;
  }

  function setProgress(p) {
    if (p) $("progress").textContent = p.done + " of " + p.total + " worlds answered";
  }

  async function intro() {
    let data;
    try { data = await getTask(true); } catch (e) { fail(String(e.message || e)); return; }
    if (data.title) { $("title").textContent = data.title; document.title = data.title; }
    setProgress(data.progress);
    if (data.done) { show("done"); return; }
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
    $("start").focus();
  }

  async function next() {
    let data;
    try { data = await getTask(false); } catch (e) { fail(String(e.message || e)); return; }
    setProgress(data.progress);
    if (data.done) { show("done"); $("done").querySelector("h2").focus?.(); return; }
    task = data;
    seq = [];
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
    const n = t.progress ? Math.min(t.progress.done + 1, t.progress.total) : 0;
    $("task-title").textContent = (t.practice ? "Practice world" : "World " + n + " of " + t.progress.total) +
      (planner ? "" : ": you are agent " + t.agent);
    const img = $("grid");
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
      $("message").textContent = "Complete: press Submit (or Enter).";
      $("message").className = "ok";
    }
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

  async function submit(ev) {
    ev.preventDefault();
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
    sending = true;
    $("submit").disabled = true;
    try {
      const r = await fetch(api + "/answer", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      const data = await r.json().catch(() => ({}));
      if (r.ok || r.status === 409) {
        sending = false;
        await next();
        return;
      }
      $("message").textContent = data.error || ("The server refused the answer (HTTP " + r.status + ").");
      $("message").className = "error";
    } catch (e) {
      $("message").textContent = "Could not reach the server; your answer was not stored. Try again.";
      $("message").className = "error";
    }
    sending = false;
    update();
  }

  document.addEventListener("DOMContentLoaded", () => {
    $("start").addEventListener("click", next);
    $("retry").addEventListener("click", intro);
    $("typed").addEventListener("input", typed);
    $("clear").addEventListener("click", () => { seq = []; update(); $("typed").focus(); });
    $("answer").addEventListener("submit", submit);
    intro();
  });
})();
