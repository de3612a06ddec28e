/*
 * The stimulus player: the 16-joint skeleton seen from the front, orthographic, on a Canvas2D.
 *
 * "Front" is defined per gait: the walking direction is the root's horizontal displacement over
 * the clip (the pelvis facing, (left_hip - right_hip) x up, when the walker barely moves), and the
 * camera looks back along it, so the walker comes towards the viewer. Screen x is the walker's
 * left (up x forward; a mirror view: their left hand is on the viewer's right), screen y is up.
 * The lateral coordinate is taken relative to the root's mean, so sway is kept but a walker
 * drifting sideways stays in the picture.
 *
 * Timing: the frame shown is floor(elapsed_s * fps) (METHOD.md section 2: the capture frame rate),
 * so playback speed does not depend on the screen's refresh rate. A capture frame that was never
 * drawn because the screen refreshed too late counts as a dropped frame.
 *
 * No data is ever written as HTML: the player only draws on its canvas.
 */
(function (global) {
  "use strict";

  // Canonical joint order (service/core/gait/gait.py JOINT_NAMES).
  var ROOT = 0, NECK = 2, HEAD = 3;
  var L_HIP = 10, R_HIP = 13;
  var BONES = [
    [0, 1], [1, 2], [2, 3],
    [2, 4], [4, 5], [5, 6],
    [2, 7], [7, 8], [8, 9],
    [0, 10], [10, 11], [11, 12],
    [0, 13], [13, 14], [14, 15],
  ];
  var MIN_TRAVEL_M = 0.2; // below this the root trajectory says little about the heading
  var HEAD_ROOM_M = 0.14; // the head is drawn as a disc above the head joint

  function horizontalUnit(x, z) {
    var n = Math.hypot(x, z);
    return n > 1e-9 ? [x / n, z / n] : null;
  }

  /* The walking direction (horizontal unit vector [x, z]) of frames[t][joint][xyz]. */
  function heading(frames) {
    var T = frames.length;
    var first = frames[0][ROOT], last = frames[T - 1][ROOT];
    var dx = last[0] - first[0], dz = last[2] - first[2];
    if (Math.hypot(dx, dz) >= MIN_TRAVEL_M) {
      return horizontalUnit(dx, dz);
    }
    // Pelvis facing averaged over the clip: (left_hip - right_hip) x up, with up = +y,
    // is (-h_z, 0, h_x) for h = left_hip - right_hip.
    var fx = 0, fz = 0;
    for (var t = 0; t < T; t++) {
      var l = frames[t][L_HIP], r = frames[t][R_HIP];
      fx += -(l[2] - r[2]);
      fz += l[0] - r[0];
    }
    return horizontalUnit(fx, fz) || [0, 1];
  }

  /*
   * Project every frame to the front view. Returns {points: [T][16][2] in metres (x = walker's
   * left, y = up), bounds: {minX, maxX, minY, maxY}}.
   */
  function projectFront(frames) {
    var f = heading(frames);
    // up x forward with up = (0, 1, 0) and forward = (f0, 0, f1) is (f1, 0, -f0).
    var lx = f[1], lz = -f[0];
    var T = frames.length, t, j;
    var meanLateral = 0;
    for (t = 0; t < T; t++) {
      meanLateral += frames[t][ROOT][0] * lx + frames[t][ROOT][2] * lz;
    }
    meanLateral /= T;
    var points = new Array(T);
    var minX = Infinity, maxX = -Infinity, minY = Infinity, maxY = -Infinity;
    for (t = 0; t < T; t++) {
      var pose = frames[t], row = new Array(pose.length);
      for (j = 0; j < pose.length; j++) {
        var x = pose[j][0] * lx + pose[j][2] * lz - meanLateral;
        var y = pose[j][1];
        row[j] = [x, y];
        if (x < minX) minX = x;
        if (x > maxX) maxX = x;
        if (y < minY) minY = y;
        if (y > maxY) maxY = y;
      }
      points[t] = row;
    }
    return { points: points, forward: f, bounds: { minX: minX, maxX: maxX, minY: minY, maxY: maxY } };
  }

  function frameAt(elapsedS, fps) {
    return Math.floor(elapsedS * fps);
  }

  /*
   * new Player(canvas, {fps, joints}, {onFirstViewingComplete, onStateChange})
   * .play() starts (or restarts) one viewing; .watchedMs() and .droppedFrames() are cumulative.
   */
  function Player(canvas, stimulus, callbacks) {
    var joints = stimulus.joints || stimulus.frames;
    if (!Array.isArray(joints) || joints.length < 2) {
      throw new Error("stimulus has " + (joints ? joints.length : "no") + " frames; expected at least 2");
    }
    if (!(stimulus.fps > 0)) {
      throw new Error("stimulus fps is " + stimulus.fps + "; expected a positive number");
    }
    this.canvas = canvas;
    this.fps = stimulus.fps;
    this.nFrames = joints.length;
    this.projection = projectFront(joints);
    this.callbacks = callbacks || {};
    this.viewings = 0;
    this.playing = false;
    this._watchedMs = 0;
    this._dropped = 0;
    this._startedAt = null;
    this._lastFrame = -1;
    this._raf = null;
    this.resize();
    this.draw(0);
    var self = this;
    // A rotated phone or a resized window keeps a sharp, fitted figure.
    this._onResize = function () { self.resize(); self.draw(Math.max(self._lastFrame, 0)); };
    global.addEventListener("resize", this._onResize);
  }

  Player.prototype.resize = function () {
    var ratio = global.devicePixelRatio || 1;
    var rect = this.canvas.getBoundingClientRect();
    var w = Math.max(1, Math.round((rect.width || this.canvas.width) * ratio));
    var h = Math.max(1, Math.round((rect.height || this.canvas.height) * ratio));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
  };

  Player.prototype.draw = function (frame) {
    var ctx = this.canvas.getContext("2d");
    var W = this.canvas.width, H = this.canvas.height;
    var b = this.projection.bounds;
    // Scale to fit the whole clip (every frame), keeping the aspect ratio, with room above
    // the head joint for the head's disc and a margin all round.
    var top = b.maxY + HEAD_ROOM_M;
    var spanX = Math.max(b.maxX - b.minX, 0.5), spanY = Math.max(top - b.minY, 0.5);
    var scale = 0.9 * Math.min(W / spanX, H / spanY);
    var cx = (b.minX + b.maxX) / 2, cy = (b.minY + top) / 2;
    function sx(x) { return W / 2 + (x - cx) * scale; }
    function sy(y) { return H / 2 - (y - cy) * scale; }

    ctx.fillStyle = "#f4f4f1";
    ctx.fillRect(0, 0, W, H);
    // The floor line at the lowest point of the clip.
    ctx.strokeStyle = "#c9c9c3";
    ctx.lineWidth = Math.max(1, W / 300);
    ctx.beginPath();
    ctx.moveTo(0, sy(b.minY));
    ctx.lineTo(W, sy(b.minY));
    ctx.stroke();

    var pose = this.projection.points[Math.min(frame, this.nFrames - 1)];
    ctx.strokeStyle = "#2b3440";
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    ctx.lineWidth = Math.max(2, scale * 0.045);
    ctx.beginPath();
    for (var i = 0; i < BONES.length; i++) {
      var a = pose[BONES[i][0]], c = pose[BONES[i][1]];
      ctx.moveTo(sx(a[0]), sy(a[1]));
      ctx.lineTo(sx(c[0]), sy(c[1]));
    }
    ctx.stroke();
    // The head as a disc sized from the neck-head segment.
    var neck = pose[NECK], head = pose[HEAD];
    var r = Math.max(4, 0.6 * Math.hypot(head[0] - neck[0], head[1] - neck[1]) * scale);
    ctx.fillStyle = "#2b3440";
    ctx.beginPath();
    ctx.arc(sx(head[0]), sy(head[1]) - r * 0.3, r, 0, 2 * Math.PI);
    ctx.fill();
  };

  Player.prototype.play = function () {
    var self = this;
    if (self.playing) return;
    self.playing = true;
    self._startedAt = null;
    self._lastFrame = -1;
    if (self.callbacks.onStateChange) self.callbacks.onStateChange("playing");
    var tick = function (now) {
      if (self._startedAt === null) self._startedAt = now;
      var elapsedS = (now - self._startedAt) / 1000;
      var frame = frameAt(elapsedS, self.fps);
      if (frame >= self.nFrames) {
        self._finish(self.nFrames / self.fps * 1000);
        return;
      }
      if (frame > self._lastFrame + 1 && self._lastFrame >= 0) {
        self._dropped += frame - self._lastFrame - 1;
      }
      if (frame !== self._lastFrame) {
        self.draw(frame);
        self._lastFrame = frame;
      }
      self._raf = global.requestAnimationFrame(tick);
    };
    self._raf = global.requestAnimationFrame(tick);
  };

  Player.prototype._finish = function (durationMs) {
    // The frames after the last one drawn were skipped by a late refresh.
    if (this._lastFrame < this.nFrames - 1) {
      this._dropped += this.nFrames - 1 - Math.max(this._lastFrame, 0);
    }
    this.draw(this.nFrames - 1);
    this._lastFrame = this.nFrames - 1;
    this.playing = false;
    this._watchedMs += durationMs;
    this.viewings += 1;
    if (this.viewings === 1 && this.callbacks.onFirstViewingComplete) {
      this.callbacks.onFirstViewingComplete();
    }
    if (this.callbacks.onStateChange) this.callbacks.onStateChange("ended");
  };

  /* Stop without counting a viewing (the trial is being left); keeps the watched time. */
  Player.prototype.stop = function () {
    if (this._raf !== null) global.cancelAnimationFrame(this._raf);
    global.removeEventListener("resize", this._onResize);
    if (this.playing && this._startedAt !== null) {
      this._watchedMs += global.performance.now() - this._startedAt;
    }
    this.playing = false;
  };

  Player.prototype.watchedMs = function () {
    var running = this.playing && this._startedAt !== null ? global.performance.now() - this._startedAt : 0;
    return Math.round(this._watchedMs + running);
  };

  Player.prototype.droppedFrames = function () {
    return this._dropped;
  };

  global.DemeanorPlayer = {
    Player: Player,
    heading: heading,
    projectFront: projectFront,
    frameAt: frameAt,
    BONES: BONES,
  };
})(window);
