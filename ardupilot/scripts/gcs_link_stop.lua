--[[
gcs_link_stop.lua: stop an ArduPilot Copter on the vehicle when the ground station's setpoints stop.

Why: this ground station flies the Copter with SET_ATTITUDE_TARGET (body rates and thrust) in
GUIDED_NOGPS. When the uplink is lost, ArduPilot's GUID_TIMEOUT only levels the vehicle and holds its
altitude (ModeGuided::angle_control_run): it keeps its horizontal speed until the GCS failsafe
(FS_GCS_TIMEOUT, counted on our HEARTBEAT, checked at 3 Hz) lands it, seconds later and metres away.
This script watches the SET_ATTITUDE_TARGET messages themselves, on the vehicle, and when none has
arrived for GLS_TIMEOUT seconds it leans the vehicle against its own velocity (angle targets through
vehicle:set_target_angle_and_climbrate, which ModeGuided::set_angle flies in GUIDED and GUIDED_NOGPS)
until it stands still, at constant altitude, and holds it there. The ground station's next setpoint
takes over again at once (it replaces the angle target: same mode, nothing to undo). If the setpoints
stay away for GLS_LAND seconds, the script switches to LAND (normally the GCS failsafe does so first).

Needs: a velocity estimate (the mocap fed to the EKF as external navigation: ahrs:get_velocity_NED()
returns nil without one; then the script can only level the vehicle, as GUID_TIMEOUT does, and land
it after GLS_LAND). Firmware with the scripting bindings used below (ArduPilot's
libraries/AP_Scripting/docs/docs.lua): mavlink:init, mavlink:register_rx_msgid, mavlink:receive_chan,
vehicle:get_mode, vehicle:set_mode, vehicle:get_likely_flying, vehicle:set_target_angle_and_climbrate,
arming:is_armed, ahrs:get_velocity_NED, ahrs:get_yaw, param:add_table, param:add_param, param:get,
millis, gcs:send_text. Set SCR_ENABLE 1, copy this file to the SD card's APM/scripts/ and reboot;
the GLS_ parameters appear after that boot.

Parameters (a scripting parameter table, prefix GLS_):
  GLS_ENABLE   1      0 = the script watches but never acts
  GLS_TIMEOUT  0.1 s  no SET_ATTITUDE_TARGET this long, in flight, in GUIDED or GUIDED_NOGPS: stop
  GLS_ANGLE    45 deg the largest lean the stop uses, held to ANGLE_MAX / ATC_ANGLE_MAX (30 deg by default:
               raise it to 45 for a shorter stop)
  GLS_GAIN     2.5/s  horizontal acceleration asked per m/s of speed (a velocity loop around zero)
  GLS_LAND     3 s    still no setpoint this long after the stop began: LAND (0 = never)
]]

local PARAM_TABLE_KEY = 73
local PARAM_PREFIX = "GLS_"
local MSG_ID_SET_ATTITUDE_TARGET = 82
local MODE_GUIDED = 4
local MODE_LAND = 9
local MODE_GUIDED_NOGPS = 20
local RUN_PERIOD_MS = 20
local RX_QUEUE_DEPTH = 10
local GRAVITY_MSS = 9.80665
local SEVERITY_WARNING = 4

assert(param:add_table(PARAM_TABLE_KEY, PARAM_PREFIX, 5), "gcs_link_stop: could not add the GLS_ parameter table")
assert(param:add_param(PARAM_TABLE_KEY, 1, "ENABLE", 1), "gcs_link_stop: could not add GLS_ENABLE")
assert(param:add_param(PARAM_TABLE_KEY, 2, "TIMEOUT", 0.1), "gcs_link_stop: could not add GLS_TIMEOUT")
assert(param:add_param(PARAM_TABLE_KEY, 3, "ANGLE", 45), "gcs_link_stop: could not add GLS_ANGLE")
assert(param:add_param(PARAM_TABLE_KEY, 4, "GAIN", 2.5), "gcs_link_stop: could not add GLS_GAIN")
assert(param:add_param(PARAM_TABLE_KEY, 5, "LAND", 3), "gcs_link_stop: could not add GLS_LAND")

-- every SET_ATTITUDE_TARGET the vehicle receives is copied to this queue (AP_Scripting::handle_message,
-- called from GCS_MAVLINK::packetReceived before the vehicle's own handler, which still flies it)
mavlink:init(RX_QUEUE_DEPTH, 1)
mavlink:register_rx_msgid(MSG_ID_SET_ATTITUDE_TARGET)

local last_setpoint_ms = nil   -- when the newest SET_ATTITUDE_TARGET arrived (its receive time)
local stop_since_ms = nil      -- when the stop began (nil: not stopping)
local stop_yaw_deg = 0.0       -- the heading held while stopping
local landed_by_us = false     -- LAND asked once per stop

local function param_value(name)
  local v = param:get(name)
  if v == nil then
    error("gcs_link_stop: parameter " .. name .. " not found")
  end
  return v
end

-- the lean limit of the stop [deg]: GLS_ANGLE within the vehicle's own lean limit (ATC_ANGLE_MAX [deg]
-- from 4.7, ANGLE_MAX [cdeg] before)
local function lean_limit_deg()
  local limit = param_value(PARAM_PREFIX .. "ANGLE")
  local angle_max_deg = param:get("ATC_ANGLE_MAX")
  if angle_max_deg == nil then
    local angle_max_cdeg = param:get("ANGLE_MAX")
    if angle_max_cdeg ~= nil then
      angle_max_deg = angle_max_cdeg * 0.01
    end
  end
  if angle_max_deg ~= nil and angle_max_deg < limit then
    limit = angle_max_deg
  end
  return math.max(limit, 0.0)
end

-- drain the queue: the newest receive time of a setpoint
local function read_setpoints()
  for _ = 1, RX_QUEUE_DEPTH + 1 do
    local msg, _chan, received_ms = mavlink:receive_chan()
    if msg == nil then
      return
    end
    last_setpoint_ms = received_ms:tofloat()
  end
end

-- roll and pitch [deg] that tilt the thrust to give the horizontal acceleration (a_north, a_east)
-- [m/s^2] at heading yaw [rad], level flight's relation (forward: pitch nose down; right: roll right)
local function lean_for(a_north, a_east, yaw)
  local a_forward = a_north * math.cos(yaw) + a_east * math.sin(yaw)
  local a_right = -a_north * math.sin(yaw) + a_east * math.cos(yaw)
  local pitch = math.atan(-a_forward / GRAVITY_MSS)
  local roll = math.atan(a_right * math.cos(pitch) / GRAVITY_MSS)
  return math.deg(roll), math.deg(pitch)
end

-- one tick of the stop: lean against the velocity (nil velocity: level), climb rate zero
local function stop_tick()
  local roll_deg, pitch_deg = 0.0, 0.0
  local velocity = ahrs:get_velocity_NED()
  if velocity ~= nil then
    local gain = param_value(PARAM_PREFIX .. "GAIN")
    local a_north, a_east = -gain * velocity:x(), -gain * velocity:y()
    local a_max = GRAVITY_MSS * math.tan(math.rad(lean_limit_deg()))
    local a = math.sqrt(a_north * a_north + a_east * a_east)
    if a > a_max and a > 0.0 then
      a_north, a_east = a_north * a_max / a, a_east * a_max / a
    end
    roll_deg, pitch_deg = lean_for(a_north, a_east, math.rad(stop_yaw_deg))
  end
  vehicle:set_target_angle_and_climbrate(roll_deg, pitch_deg, stop_yaw_deg, 0.0, false, 0.0)
end

local function update()
  read_setpoints()
  local now_ms = millis():tofloat()
  local mode = vehicle:get_mode()
  local guided = mode == MODE_GUIDED or mode == MODE_GUIDED_NOGPS
  local watching = arming:is_armed() and vehicle:get_likely_flying() and last_setpoint_ms ~= nil
  local quiet_s = watching and (now_ms - last_setpoint_ms) * 0.001 or 0.0
  if not watching or quiet_s < param_value(PARAM_PREFIX .. "TIMEOUT") or param_value(PARAM_PREFIX .. "ENABLE") < 0.5 then
    if stop_since_ms ~= nil and watching then
      gcs:send_text(SEVERITY_WARNING, "GLS: setpoints back, stop ended")
    end
    stop_since_ms = nil
    landed_by_us = false
    if not arming:is_armed() then
      last_setpoint_ms = nil  -- a new flight watches only after its own first setpoint
    end
    return update, RUN_PERIOD_MS
  end
  if stop_since_ms == nil then
    if not guided then
      return update, RUN_PERIOD_MS  -- another mode flies the vehicle (LAND, a failsafe): nothing to stop
    end
    stop_since_ms = now_ms
    stop_yaw_deg = math.deg(ahrs:get_yaw())
    gcs:send_text(SEVERITY_WARNING, string.format("GLS: no setpoint for %.2f s, stopping", quiet_s))
  end
  local land_s = param_value(PARAM_PREFIX .. "LAND")
  if land_s > 0.0 and not landed_by_us and (now_ms - stop_since_ms) * 0.001 >= land_s and guided then
    landed_by_us = true
    gcs:send_text(SEVERITY_WARNING, "GLS: setpoints still gone, LAND")
    vehicle:set_mode(MODE_LAND)
    return update, RUN_PERIOD_MS
  end
  if guided then
    stop_tick()
  end
  return update, RUN_PERIOD_MS
end

gcs:send_text(6, "GLS: gcs_link_stop running")
return update, RUN_PERIOD_MS
