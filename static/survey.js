// Video gate of the clip pages: answers and the Next button unlock only after the clip has
// played once to the end; then it loops. watched_s is the total of the ranges actually played,
// which the server checks against the clip's duration. Playback errors are reported.
(function () {
  "use strict";
  var form = document.getElementById("clip-form");
  var video = document.getElementById("clip-video");
  if (!form || !video) return;
  var answers = document.getElementById("answers");
  var next = document.getElementById("next-button");
  var watched = form.querySelector("input[name=watched_s]");
  var status = document.getElementById("gate-status");
  var playButton = document.getElementById("play-button");
  var clipId = video.getAttribute("data-clip-id");
  var unlocked = false;

  function playedSeconds() {
    var total = 0;
    for (var i = 0; i < video.played.length; i++) {
      total += video.played.end(i) - video.played.start(i);
    }
    return total;
  }

  function report(kind, detail) {
    try {
      fetch("/survey/events", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        credentials: "same-origin",
        body: JSON.stringify({ clip_id: clipId, kind: kind, detail: String(detail).slice(0, 2000) }),
        keepalive: true,
      });
    } catch (e) { /* reporting must never break the page */ }
  }

  function unlock() {
    if (unlocked) return;
    unlocked = true;
    watched.value = playedSeconds().toFixed(3);
    answers.disabled = false;
    next.disabled = false;
    status.textContent = "The questions are now open. The clip keeps playing if you want to look again.";
    video.loop = true;
    tryPlay();
  }

  function tryPlay() {
    var p = video.play();
    if (p && p.catch) {
      p.catch(function (err) {
        playButton.hidden = false;
        if (!unlocked) status.textContent = "Press “Play the clip” to start it.";
        report("autoplay_blocked", err && err.name);
      });
    }
  }

  video.addEventListener("ended", unlock);
  video.addEventListener("playing", function () { playButton.hidden = true; });
  // With <source> children a bad file fires "error" on the <source>, not on the <video>.
  function failed(detail) {
    status.textContent = "The clip could not be played. Please reload the page; if it keeps failing, tell the researcher.";
    playButton.hidden = true;
    report("error", detail);
  }
  video.addEventListener("error", function () {
    var e = video.error;
    failed(e ? "video code " + e.code + ": " + (e.message || "") : "video error");
  });
  var source = video.querySelector("source");
  if (source) source.addEventListener("error", function () {
    failed("source failed (networkState " + video.networkState + ")");
  });
  video.addEventListener("stalled", function () { report("stalled", "at " + video.currentTime.toFixed(2) + " s"); });
  playButton.addEventListener("click", function () { playButton.hidden = true; tryPlay(); });

  form.addEventListener("submit", function (event) {
    if (!unlocked) { event.preventDefault(); return; }
    watched.value = Math.max(Number(watched.value), playedSeconds()).toFixed(3);
    next.disabled = true;  // one submission per click; the server is idempotent anyway
    next.textContent = "Saving…";
  });
  // Back/forward cache: a restored page must not keep a "Saving…" button.
  window.addEventListener("pageshow", function (event) {
    if (event.persisted) { next.disabled = !unlocked; }
  });

  if (video.readyState >= 2 && video.paused) tryPlay();
  else video.addEventListener("canplay", function once() { video.removeEventListener("canplay", once); if (video.paused && !video.ended) tryPlay(); });
})();
