/*
 * The participant's journey: consent -> optional demographics -> instructions -> trials ->
 * completion, on top of the participant JSON API (INTERFACES.md).
 *
 * Nothing is lost on a reload or a dropped connection:
 * - the session token and every answer not yet confirmed by the server live in localStorage
 *   (sessionStorage, then memory, when storage is refused), keyed by study, platform and worker;
 * - answers are queued when given and re-sent with exponential backoff until the server answers
 *   201/200 (or 409: an answer is already stored, which is never overwritten);
 * - on load, a stored token resumes: unsent answers are re-sent, the server's state says which
 *   trials are answered, and the first unanswered one is shown again from the start;
 * - the completion code (MTurk submit, Prolific redirect) is shown only after every answer is
 *   confirmed and /complete has succeeded.
 * All data goes into the page through textContent / value / attributes, never parsed as markup.
 */
(function () {
  "use strict";

  var config = JSON.parse(document.getElementById("study-config").textContent);
  var $ = function (id) { return document.getElementById(id); };

  // ---------------------------------------------------------------- storage
  var memoryStore = {};
  function pickStorage() {
    var candidates = [window.localStorage, window.sessionStorage];
    for (var i = 0; i < candidates.length; i++) {
      try {
        var s = candidates[i];
        s.setItem("demeanor:probe", "1");
        s.removeItem("demeanor:probe");
        return s;
      } catch (e) { /* refused (private mode, quota): try the next */ }
    }
    return {
      getItem: function (k) { return Object.prototype.hasOwnProperty.call(memoryStore, k) ? memoryStore[k] : null; },
      setItem: function (k, v) { memoryStore[k] = String(v); },
      removeItem: function (k) { delete memoryStore[k]; },
    };
  }
  var storage = pickStorage();

  function randomId() {
    var bytes = new Uint8Array(16);
    window.crypto.getRandomValues(bytes);
    return Array.prototype.map.call(bytes, function (b) { return ("0" + b.toString(16)).slice(-2); }).join("");
  }

  var workerId = config.worker_id;
  if (config.platform === "direct") {
    // A direct participant has no platform id: a random one kept in the browser, so a reload
    // (or a return later) is the same participant.
    var idKey = "demeanor:" + config.slug + ":direct-id";
    workerId = storage.getItem(idKey);
    if (!workerId) {
      workerId = "direct-" + randomId();
      storage.setItem(idKey, workerId);
    }
  }
  var recordKey = "demeanor:" + config.slug + ":" + config.platform + ":" + workerId;

  function loadRecord() {
    try {
      var parsed = JSON.parse(storage.getItem(recordKey) || "null");
      if (parsed && typeof parsed === "object") return parsed;
    } catch (e) { /* a corrupt record starts afresh; the server still has the answers */ }
    return {};
  }
  var record = loadRecord();
  record.pending = record.pending || {};
  record.answered = record.answered || {};
  function saveRecord() {
    storage.setItem(recordKey, JSON.stringify(record));
    // Visible to tests and to anyone inspecting the page: answers not yet confirmed.
    document.body.setAttribute("data-pending", String(Object.keys(record.pending || {}).length));
  }

  // ---------------------------------------------------------------- steps and status
  function show(step) {
    var sections = document.querySelectorAll("[data-step]");
    for (var i = 0; i < sections.length; i++) {
      sections[i].hidden = sections[i].getAttribute("data-step") !== step;
    }
    var heading = document.querySelector('[data-step="' + step + '"] h1');
    if (heading) heading.focus({ preventScroll: false });
    document.body.setAttribute("data-current-step", step);
  }
  function setStatus(text) { $("status").textContent = text || ""; }
  function fail(message) {
    $("error-text").textContent = message;
    show("error");
  }

  // ---------------------------------------------------------------- HTTP with retries
  function sleep(ms) { return new Promise(function (r) { setTimeout(r, ms); }); }
  function backoffMs(attempt) {
    var base = Math.min(15000, 500 * Math.pow(2, attempt));
    return base / 2 + Math.random() * base / 2;
  }
  function detailOf(body, status) {
    if (body && body.detail !== undefined) {
      return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
    }
    return "the server answered " + status;
  }

  /*
   * Send until the server gives a definite answer. Network errors, 5xx, 408 and 429 are retried
   * with backoff for ever (the participant sees that we are retrying); other answers resolve
   * with {status, body}.
   */
  function request(method, url, body) {
    var attempt = 0;
    function once() {
      var init = { method: method, headers: { Accept: "application/json" }, cache: "no-store" };
      if (body !== undefined) {
        init.headers["Content-Type"] = "application/json";
        init.body = JSON.stringify(body);
      }
      return fetch(url, init).then(function (response) {
        if (response.status >= 500 || response.status === 408 || response.status === 429) {
          throw new Error("server answered " + response.status);
        }
        return response.text().then(function (text) {
          var parsed = null;
          try { parsed = text ? JSON.parse(text) : null; } catch (e) { parsed = null; }
          if (attempt > 0) setStatus("");
          return { status: response.status, body: parsed };
        });
      }).catch(function (error) {
        if (error && error.definite) throw error;
        attempt += 1;
        setStatus("Connection problem; retrying… (" + attempt + ")");
        return sleep(backoffMs(attempt)).then(once);
      });
    }
    return once();
  }

  // ---------------------------------------------------------------- session
  var trials = [];
  var stimulusCache = {};
  var bundle = null; // the session's clips in one download (a promise): loadBundle
  var player = null;
  var currentIndex = -1;

  function sessionUrl(suffix) {
    return config.api.session_base + encodeURIComponent(record.token) + (suffix || "");
  }

  function createSession() {
    var body = { platform: config.platform, worker_id: workerId };
    var ids = config.platform_ids || {};
    Object.keys(ids).forEach(function (k) { if (ids[k] !== null && ids[k] !== "") body[k] = ids[k]; });
    // Creating the session is the participant's consent: it happens only after they agreed.
    show("loading");
    return request("POST", config.api.sessions, body).then(function (res) {
      if (res.status === 201 || res.status === 200) {
        record.token = res.body.token;
        trials = res.body.trials || [];
        saveRecord();
        bundle = null; // a new token: the bundle comes under it
        loadBundle();
        markAnswered(trials);
        flushPending(); // answers queued under an earlier token go out under this one
        return sendDemographics().then(function (ok) {
          if (!ok) return;
          if (record.stage === "trials") nextTrial(); else show("instructions");
        });
      } else if (res.status === 409) {
        goToRefusal();
      } else {
        fail(detailOf(res.body, res.status));
      }
    });
  }

  function markAnswered(list) {
    (list || []).forEach(function (t) {
      if (t.answered) record.answered[String(t.id)] = true;
    });
    saveRecord();
  }

  /* Optional demographics, sent once the session exists (retried like answers). */
  function sendDemographics() {
    if (!record.demographics || record.demographics_sent) return Promise.resolve(true);
    return request("POST", sessionUrl("/demographics"), record.demographics).then(function (res) {
      if (res.status === 200 || res.status === 201 || res.status === 204) {
        record.demographics_sent = true;
        saveRecord();
        return true;
      }
      fail("Your answers about yourself could not be stored: " + detailOf(res.body, res.status));
      return false;
    });
  }

  /* The server's view of an existing session; returns false when the token is unknown. */
  function fetchState() {
    return request("GET", sessionUrl()).then(function (res) {
      // 404: unknown token, whatever its shape (a damaged record, or revoked: the server keeps
      // only the newest few tokens of a worker); 422 is kept for older servers.
      if ([401, 404, 410, 422].indexOf(res.status) >= 0) return false;
      if (res.status !== 200) { fail(detailOf(res.body, res.status)); return null; }
      var state = res.body || {};
      trials = state.trials || trials;
      markAnswered(trials);
      loadBundle();
      var completion = state.completion || (state.completion_code ? state : null);
      if (completion && completion.completion_code) {
        record.completion = { completion_code: completion.completion_code, redirect_url: completion.redirect_url || null };
      }
      saveRecord();
      return true;
    });
  }

  function resume() {
    show("loading");
    return fetchState().then(function (known) {
      if (known === null) return;
      if (known === false) {
        // The server no longer knows this token: signing up again with the same worker id
        // resumes the same trials under a new token (the API rotates tokens on resume). Unsent
        // answers stay queued; their trial ids are unchanged.
        delete record.token;
        saveRecord();
        return createSession();
      }
      flushPending();
      return sendDemographics().then(function (ok) {
        if (!ok) return;
        if (record.stage !== "trials") { show("instructions"); return; }
        nextTrial();
      });
    });
  }

  // ---------------------------------------------------------------- answers queue
  var flushing = false;
  var flushWaiters = [];
  function pendingIds() { return Object.keys(record.pending); }

  function flushPending() {
    if (flushing) return;
    var ids = pendingIds();
    if (!ids.length) {
      var waiters = flushWaiters; flushWaiters = [];
      waiters.forEach(function (w) { w(); });
      return;
    }
    flushing = true;
    var id = ids[0];
    setStatus("Saving…");
    request("POST", sessionUrl("/trials/" + encodeURIComponent(id) + "/response"), record.pending[id])
      .then(function (res) {
        flushing = false;
        if (res.status === 201 || res.status === 200) {
          delete record.pending[id];
          record.answered[id] = true;
          saveRecord();
          setStatus("Saved");
          flushPending();
        } else if (res.status === 409) {
          // Either this trial already has a stored answer (never overwritten: done), or the
          // session or study takes no more answers: the server's state tells which.
          var refusal = detailOf(res.body, res.status);
          delete record.answered[id];
          flushing = true; // hold the queue while asking
          fetchState().then(function (known) {
            flushing = false;
            if (known && record.answered[id]) {
              delete record.pending[id];
              saveRecord();
              flushPending();
            } else if (known) {
              fail("Your answer could not be stored: " + refusal);
            }
          });
        } else if (res.status === 404 && /token/i.test(detailOf(res.body, 404))) {
          // The token stopped working: sign the same worker up again (resumes the session);
          // the queue is sent again under the new token.
          delete record.token;
          saveRecord();
          createSession();
        } else {
          fail("Your answer could not be stored: " + detailOf(res.body, res.status));
        }
      });
  }

  function whenAllSaved() {
    return new Promise(function (resolve) {
      flushWaiters.push(resolve);
      flushPending();
    });
  }

  // ---------------------------------------------------------------- trials
  function itemName(item) { return typeof item === "string" ? item : item.name || item.id; }
  function itemLabel(item) {
    var name = itemName(item);
    if (typeof item === "object" && item.label) return item.label;
    var definition = (config.items_by_name || {})[name];
    return (definition && definition.label) || name;
  }

  /* The points of an item's scale: its own lo..hi and anchors, else the study's default. */
  function scaleOf(item) {
    var definition = typeof item === "object" ? item : (config.items_by_name || {})[itemName(item)];
    if (!definition || typeof definition.lo !== "number" || typeof definition.hi !== "number") {
      return config.scale;
    }
    var points = [];
    for (var v = definition.lo; v <= definition.hi; v++) {
      var anchors = definition.anchors || [];
      points.push({ value: v, label: anchors[v - definition.lo] || "" });
    }
    return points;
  }

  function isAnswered(trial) {
    var id = String(trial.id);
    return Boolean(record.answered[id] || record.pending[id]);
  }

  function updateProgress() {
    var done = trials.filter(isAnswered).length;
    $("progress").max = Math.max(1, trials.length);
    $("progress").value = done;
    $("trial-total").textContent = String(trials.length);
  }

  function buildItems(trial) {
    var container = $("items");
    container.replaceChildren();
    var template = $("likert-item");
    (trial.items || config.items).forEach(function (item, index) {
      var name = itemName(item);
      var node = template.content.firstElementChild.cloneNode(true);
      node.setAttribute("data-item", name);
      var legend = node.querySelector("legend");
      legend.textContent = itemLabel(item);
      legend.id = "item-" + index + "-label";
      var scale = node.querySelector(".scale");
      scaleOf(item).forEach(function (point) {
        var label = document.createElement("label");
        label.className = "point";
        var input = document.createElement("input");
        input.type = "radio";
        input.name = "item-" + index;
        input.value = String(point.value);
        input.setAttribute("data-item", name);
        var number = document.createElement("span");
        number.className = "point-value";
        number.textContent = String(point.value);
        var text = document.createElement("span");
        text.className = "point-label";
        text.textContent = point.label;
        label.appendChild(input);
        label.appendChild(number);
        label.appendChild(text);
        scale.appendChild(label);
      });
      container.appendChild(node);
    });
  }

  function unlock() {
    var sets = document.querySelectorAll("#items fieldset");
    for (var i = 0; i < sets.length; i++) sets[i].disabled = false;
    $("unlock-hint").hidden = true;
    $("replay").disabled = false;
    updateNextButton();
    var first = document.querySelector("#items input");
    if (first) first.focus();
  }

  function collectRatings() {
    var ratings = {};
    var sets = document.querySelectorAll("#items fieldset");
    for (var i = 0; i < sets.length; i++) {
      var checked = sets[i].querySelector("input:checked");
      if (!checked) return null;
      ratings[sets[i].getAttribute("data-item")] = parseInt(checked.value, 10);
    }
    return ratings;
  }

  function updateNextButton() {
    var viewed = player && player.viewings > 0;
    $("next").disabled = !(viewed && collectRatings() !== null);
  }

  /*
   * Every clip of the session in one download, started as soon as the session exists, so no
   * trial waits for its own. One attempt: if it fails, each trial fetches its clip itself
   * (loadStimulus), with retries.
   */
  function loadBundle() {
    if (bundle) return bundle;
    var init = { headers: { Accept: "application/json" }, cache: "no-store" };
    bundle = fetch(sessionUrl("/stimuli.json"), init).then(function (response) {
      if (!response.ok) throw new Error("the clips could not be loaded at once");
      return response.json();
    }).then(function (body) {
      var byId = {};
      ((body && body.stimuli) || []).forEach(function (clip) { byId[String(clip.id)] = clip; });
      trials.forEach(function (t) {
        var clip = byId[String(t.stimulus_id)];
        if (clip && !stimulusCache[t.stimulus_url]) stimulusCache[t.stimulus_url] = Promise.resolve(clip);
      });
    }).catch(function () { /* per-trial downloads take over */ });
    return bundle;
  }

  function loadStimulus(trial) {
    var url = trial.stimulus_url;
    return (bundle || Promise.resolve()).then(function () {
      if (!stimulusCache[url]) {
        stimulusCache[url] = request("GET", url).then(function (res) {
          if (res.status !== 200) {
            delete stimulusCache[url];
            throw new Error("the animation could not be loaded: " + detailOf(res.body, res.status));
          }
          return res.body;
        });
      }
      return stimulusCache[url];
    });
  }

  /* Fetch the next clip while this one plays, so the next trial starts without a wait. */
  function prefetchAfter(index) {
    for (var i = index + 1; i < trials.length; i++) {
      if (!isAnswered(trials[i])) {
        loadStimulus(trials[i]).catch(function () { /* shown when that trial comes */ });
        return;
      }
    }
  }

  var shownAt = null;

  function showTrial(index) {
    var trial = trials[index];
    currentIndex = index;
    shownAt = new Date().toISOString();
    $("step-trial").setAttribute("data-trial-id", String(trial.id));
    $("step-trial").setAttribute("data-trial-kind", trial.kind || "rating");
    if (player) player.stop();
    player = null;
    $("trial-number").textContent = String(index + 1);
    updateProgress();
    var instruction = trial.instruction || "";
    $("attention-instruction").textContent = instruction;
    $("attention-instruction").hidden = !instruction;
    $("trial-error").hidden = true;
    $("unlock-hint").hidden = false;
    $("replay").disabled = true;
    $("next").disabled = true;
    buildItems(trial);
    show("trial");
    $("player-state").textContent = "Loading the animation…";
    loadStimulus(trial).then(function (stimulus) {
      if (currentIndex !== index) return;
      player = new window.DemeanorPlayer.Player($("stage"), stimulus, {
        onFirstViewingComplete: unlock,
        onStateChange: function (state) {
          $("player-state").textContent = state === "playing" ? "Playing" : "Finished; replay if you like";
          $("replay").disabled = state === "playing";
          document.body.setAttribute("data-player", state);
        },
      });
      player.play();
      prefetchAfter(index);
    }).catch(function (error) { fail(String(error.message || error)); });
  }

  function nextTrial() {
    for (var i = 0; i < trials.length; i++) {
      if (!isAnswered(trials[i])) { showTrial(i); return; }
    }
    finish();
  }

  function submitTrial(event) {
    event.preventDefault();
    if (!player || player.viewings < 1) return;
    var ratings = collectRatings();
    if (ratings === null) {
      $("trial-error").textContent = "Please answer every statement before continuing.";
      $("trial-error").hidden = false;
      return;
    }
    var trial = trials[currentIndex];
    player.stop();
    record.pending[String(trial.id)] = {
      ratings: ratings,
      watched_ms: player.watchedMs(),
      dropped_frames: player.droppedFrames(),
      client_shown_at: shownAt,
      client_answered_at: new Date().toISOString(),
    };
    saveRecord();
    flushPending();
    nextTrial();
  }

  // ---------------------------------------------------------------- completion
  function finish() {
    show("finishing");
    updateProgress();
    whenAllSaved().then(function () {
      if (record.completion) return { status: 200, body: record.completion };
      return request("POST", sessionUrl("/complete"));
    }).then(function (res) {
      if (res.status === 200) {
        record.completion = res.body;
        saveRecord();
        showCompletion(res.body);
      } else if (res.status === 409) {
        // The server may still miss an answer: ask it which, and show that trial again.
        var refusal = detailOf(res.body, res.status);
        record.answered = {};
        saveRecord();
        fetchState().then(function (known) {
          if (!known) return;
          var missing = trials.some(function (t) { return !isAnswered(t); });
          // Nothing missing: the study itself refuses (closed meanwhile); say so, don't loop.
          if (missing) nextTrial(); else fail(refusal);
        });
      } else {
        fail(detailOf(res.body, res.status));
      }
    });
  }

  function showCompletion(result) {
    setStatus("");
    var code = result.completion_code;
    if (code) {
      $("completion-code").textContent = code;
      $("code-block").hidden = false;
    }
    if (config.platform === "mturk" && config.mturk_submit_url) {
      var form = $("mturk-form");
      form.action = config.mturk_submit_url;
      $("mturk-assignment-id").value = config.platform_ids.assignment_id || "";
      $("mturk-completion-code").value = code || "";
      form.hidden = false;
      $("complete-text").textContent = "All your answers are stored. Submit the HIT to finish.";
    } else if (result.redirect_url && /^https?:\/\//i.test(result.redirect_url)) {
      $("redirect-link").href = result.redirect_url;
      $("redirect-block").hidden = false;
      $("complete-text").textContent = "All your answers are stored. You will be taken back in a moment.";
      setTimeout(function () { window.location.assign(result.redirect_url); }, 4000);
    }
    show("complete");
  }

  // ---------------------------------------------------------------- keyboard
  document.addEventListener("keydown", function (event) {
    // Keys 1-5 answer the statement whose radio group has the focus.
    var target = event.target;
    if (!target || target.type !== "radio" || !/^[1-9]$/.test(event.key)) return;
    var fieldset = target.closest("fieldset");
    var choice = fieldset && fieldset.querySelector('input[value="' + event.key + '"]');
    if (choice && !fieldset.disabled) {
      choice.checked = true;
      choice.focus();
      updateNextButton();
      event.preventDefault();
    }
  });

  // ---------------------------------------------------------------- wiring
  $("consent-form").addEventListener("submit", function (event) {
    event.preventDefault();
    record.consented = true;
    saveRecord();
    if (config.demographics) show("demographics"); else createSession();
  });

  $("consent-decline").addEventListener("click", function () { show("declined"); });

  $("age-undisclosed").addEventListener("change", function () {
    $("age").disabled = this.checked;
  });

  $("demographics-form").addEventListener("submit", function (event) {
    event.preventDefault();
    var gender = document.querySelector('input[name="gender"]:checked');
    var ageText = $("age").value.trim();
    var age = null;
    if (!$("age-undisclosed").checked && ageText !== "") {
      age = Number(ageText);
      if (!Number.isInteger(age) || age < 18 || age > 120) {
        $("demographics-error").textContent = "Please give your age as a whole number from 18 to 120, or choose “Prefer not to say”.";
        $("demographics-error").hidden = false;
        $("age").focus();
        return;
      }
    }
    record.demographics = { gender: gender ? gender.value : "prefer_not_to_say", age: age };
    saveRecord();
    createSession();
  });

  $("instructions-form").addEventListener("submit", function (event) {
    event.preventDefault();
    record.stage = "trials";
    saveRecord();
    nextTrial();
  });

  $("items").addEventListener("change", updateNextButton);
  $("trial-form").addEventListener("submit", submitTrial);
  $("replay").addEventListener("click", function () { if (player) player.play(); });
  window.addEventListener("online", flushPending);

  function goToRefusal() {
    // Already completed, or the study stopped taking participants: the page says which.
    window.location.replace(config.completed_url + "?platform=" + encodeURIComponent(config.platform) +
      "&worker_id=" + encodeURIComponent(workerId));
  }

  if (record.completion) {
    showCompletion(record.completion);
  } else if (record.token) {
    resume();
  } else if (config.can_start === false) {
    goToRefusal();
  } else {
    show("consent");
  }
})();
