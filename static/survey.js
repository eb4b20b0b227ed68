// Video gate of the clip pages: answers and the Next button unlock only after the clip has
// played once to the end; then it loops. watched_s is the total of the ranges actually played,
// which the server checks against the clip's duration. Playback problems are reported.
//
// If the browser refuses to start the clip (play() rejected: autoplay blocked, as iOS Safari
// does in Low Power Mode), a large "Tap to play" control covers the video; the tap is the user
// gesture the browser wants. The questions stay locked until the clip has played to its end.
// The same control comes back whenever the clip is paused before its end by anything but its
// end (the browser saving power, a hidden tab, a system media key): without controls the
// participant would otherwise be stuck in front of a still frame.
//
// Leaving the page is a plain form POST answered by a redirect, so the next page (and the
// completion page, or the redirect to the study platform) comes only after the server has
// stored the answer; meanwhile the button says "Saving…".
(function () {
  "use strict";
  var form = document.getElementById("clip-form");
  var video = document.getElementById("clip-video");
  if (!form || !video) return;
  var answers = document.getElementById("answers");
  var next = document.getElementById("next-button");
  var watched = form.querySelector("input[name=watched_s]");
  var playedToEnd = form.querySelector("input[name=played_to_end]");
  var status = document.getElementById("gate-status");
  var playButton = document.getElementById("play-button");
  var clipId = video.getAttribute("data-clip-id");
  var isPractice = form.hasAttribute("data-practice");
  var unlocked = false;
  var mayLeave = false;  // the practice page when its clip cannot play
  var leaving = false;  // the page is being left: a pause then is not the participant's problem
  var reported = {};

  // Seconds of the clip seen playing: the larger of the browser's own record (video.played)
  // and the stretches of currentTime this page saw advance. Both, because Firefox leaves the
  // first second out of video.played (seen with Firefox ESR 153: [[1, 2]] after playing a 2 s
  // clip from 0), which would take a full watch below the server's duration − 1 s threshold.
  var seen = [];  // [start, end] stretches of currentTime seen advancing [s]
  var lastTime = null;

  function union(ranges) {
    ranges.sort(function (a, b) { return a[0] - b[0]; });
    var total = 0, start = null, end = null;
    for (var i = 0; i < ranges.length; i++) {
      if (end === null || ranges[i][0] > end) {
        if (end !== null) total += end - start;
        start = ranges[i][0];
        end = ranges[i][1];
      } else if (ranges[i][1] > end) {
        end = ranges[i][1];
      }
    }
    return end === null ? total : total + end - start;
  }

  function playedSeconds() {
    var ranges = [];
    for (var i = 0; i < video.played.length; i++) ranges.push([video.played.start(i), video.played.end(i)]);
    return Math.max(union(ranges), union(seen.slice()));
  }

  function advanced(now) {
    // No controls, so no seeking: a forward step of up to 1.5 s between two timeupdate
    // events (about 4 a second) is playback; anything else (the loop back to 0) is not.
    if (lastTime !== null && now > lastTime && now - lastTime <= 1.5) seen.push([lastTime, now]);
    // The end reached without "ended": WebKitGTK with GStreamer's h264parse (in
    // gstreamer1.0-plugins-bad) restarts a clip that was paused and played again from 0 at
    // its end, without firing "ended" and without video.loop (docs/survey.md, "Browsers").
    // A jump back from the last 0.3 s while not looping is that end.
    var wrapped = lastTime !== null && !video.loop && now < lastTime - 0.5 &&
      lastTime >= video.duration - 0.3 && playedSeconds() >= video.duration - 0.3;
    lastTime = now;
    if (wrapped && !unlocked) {
      report("ended_missing", "restarted at the end without ended", true);
      unlock();
    }
  }
  video.addEventListener("playing", function () { lastTime = video.currentTime; });
  video.addEventListener("timeupdate", function () { advanced(video.currentTime); });
  video.addEventListener("ended", function () { advanced(video.duration); });

  function report(kind, detail, once) {
    if (once) {
      if (reported[kind]) return;
      reported[kind] = true;
    }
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
    if (playedToEnd) playedToEnd.value = "1";
    answers.disabled = false;
    next.disabled = false;
    status.textContent = "The questions are now open. The clip keeps playing if you want to look again.";
    video.loop = true;
    tryPlay();
  }

  function showPlayButton(message) {
    playButton.hidden = false;
    if (!unlocked) {
      status.textContent = message;
      playButton.focus({ preventScroll: true });
    }
  }
  var REFUSED = "Your browser did not start the clip. Tap “Tap to play the clip” to start it; the questions unlock when it has played to the end.";
  var PAUSED = "The clip was paused. Tap “Tap to play the clip” to go on; the questions unlock when it has played to the end.";

  function tryPlay() {
    var p = video.play();
    if (p && p.catch) {
      p.catch(function (err) {
        var name = (err && err.name) || "error";
        // AbortError: a newer load or pause() superseded this call; not a refusal.
        if (name === "AbortError") return;
        showPlayButton(REFUSED);
        report("autoplay_blocked", name + (err && err.message ? ": " + err.message : ""), true);
      });
    }
  }

  video.addEventListener("ended", unlock);
  video.addEventListener("playing", function () { playButton.hidden = true; });
  // "pause" also fires when the clip reaches its end (then video.ended is already true).
  video.addEventListener("pause", function () {
    if (video.ended || leaving || video.error) return;
    showPlayButton(PAUSED);
    report("paused", "at " + video.currentTime.toFixed(2) + " s" + (document.hidden ? " (page hidden)" : ""), true);
  });
  window.addEventListener("pagehide", function () { leaving = true; });
  // With <source> children a bad file fires "error" on the <source>, not on the <video>.
  function failed(detail) {
    playButton.hidden = true;
    report("error", detail);
    if (isPractice) {
      // The practice only teaches the page: never let a broken practice clip stop the study.
      mayLeave = true;
      next.disabled = false;
      status.textContent = "The practice clip could not be played. You can start the survey anyway.";
      return;
    }
    status.textContent = "The clip could not be played. Please reload the page; if it keeps failing, tell the researcher.";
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
  playButton.addEventListener("click", function () {
    playButton.hidden = true;
    if (!unlocked) status.textContent = "Watch the whole clip; the questions unlock when it ends.";
    report("play_tapped", "after " + playedSeconds().toFixed(2) + " s played");
    tryPlay();
  });

  form.addEventListener("submit", function (event) {
    if (next.disabled) { event.preventDefault(); return; }  // locked, or already saving
    leaving = true;
    watched.value = Math.max(Number(watched.value), playedSeconds()).toFixed(3);
    next.disabled = true;  // one submission per click; the server is idempotent anyway
    next.setAttribute("data-label", next.textContent);
    next.textContent = "Saving…";
    status.textContent = "Saving your answers…";
  });
  // Back/forward cache: a restored page must not keep a "Saving…" button.
  window.addEventListener("pageshow", function (event) {
    if (!event.persisted) return;
    leaving = false;
    next.disabled = !(unlocked || mayLeave);
    if (next.hasAttribute("data-label")) next.textContent = next.getAttribute("data-label");
  });

  // Ask at once, whether or not data has arrived: a browser that refuses autoplay may also
  // refuse to preload, so waiting for "canplay" could wait for ever.
  if (video.paused && !video.ended) tryPlay();
})();
