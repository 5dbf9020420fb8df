// Unit tests of the pure playout buffer: `node --test viewer/test/`.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { FrameTimeline } from '../src/FrameTimeline.js';

/** Pushes frames at 30 fps that arrive with a fixed network delay. */
function fill( timeline, count, { delay = 0.05, start = 100 } = {} ) {

	for ( let seq = 0; seq < count; seq ++ ) {

		const t = start + seq / 30;
		timeline.push( seq, t, null, [ seq / count ], t + delay + 1000 );

	}

}

test( 'interpolates linearly between the frames around the playout time', () => {

	const timeline = new FrameTimeline( { delayFrames: 0 } );
	timeline.reset( 1, 30 );
	timeline.push( 0, 10.0, null, [ 0.0 ], 50.0 );
	timeline.push( 1, 10.1, null, [ 1.0 ], 50.1 );
	// Offset is 40 s; at local 50.025 the playout time is 10.025, a quarter of the way.
	assert.ok( Math.abs( timeline.sample( 50.025 ).weights[ 0 ] - 0.25 ) < 1e-6 );

} );

test( 'holds the newest frame past the end and the oldest before the start', () => {

	const timeline = new FrameTimeline( { delayFrames: 0 } );
	timeline.reset( 1, 30 );
	timeline.push( 0, 0.0, null, [ 0.2 ], 5.0 );
	timeline.push( 1, 0.1, null, [ 0.8 ], 5.1 );
	assert.ok( Math.abs( timeline.sample( 9.0 ).weights[ 0 ] - 0.8 ) < 1e-6 );
	assert.ok( Math.abs( timeline.sample( 1.0 ).weights[ 0 ] - 0.2 ) < 1e-6 );

} );

test( 'drops frames not newer than the last seq, and frames of the wrong length', () => {

	const timeline = new FrameTimeline();
	timeline.reset( 2, 30 );
	assert.equal( timeline.push( 5, 1.0, null, [ 0, 0 ], 1 ), true );
	assert.equal( timeline.push( 5, 1.1, null, [ 1, 1 ], 1 ), false );
	assert.equal( timeline.push( 3, 1.2, null, [ 1, 1 ], 1 ), false );
	assert.equal( timeline.push( 6, 1.3, null, [ 1 ], 1 ), false );
	assert.equal( timeline.droppedStale, 2 );
	assert.equal( timeline.droppedMalformed, 1 );
	assert.equal( timeline.frames.length, 1 );

} );

test( 'a reset lets seq start over (a restarted bridge counts from 0)', () => {

	const timeline = new FrameTimeline();
	timeline.reset( 1, 30 );
	timeline.push( 900, 1.0, null, [ 0 ], 1 );
	timeline.reset( 1, 30 );
	assert.equal( timeline.push( 0, 2.0, null, [ 0 ], 2 ), true );

} );

test( 'keeps at most capacity frames, dropping the oldest', () => {

	const timeline = new FrameTimeline( { capacity: 4 } );
	timeline.reset( 1, 30 );
	fill( timeline, 10 );
	assert.equal( timeline.frames.length, 4 );
	assert.equal( timeline.frames[ 0 ].seq, 6 );
	assert.equal( timeline.droppedOverflow, 6 );

} );

test( 'jitter does not move the clock offset: the least delayed frame sets it', () => {

	const timeline = new FrameTimeline( { delayFrames: 2 } );
	timeline.reset( 1, 30 );
	const delays = [ 0.02, 0.09, 0.02, 0.15, 0.03, 0.02 ];
	delays.forEach( ( delay, seq ) => timeline.push( seq, seq / 30, null, [ seq ], seq / 30 + delay ) );
	// offset = 0.02, playout = now - 0.02 - 2/30.
	assert.ok( Math.abs( timeline.playoutTime( 1.0 ) - ( 1.0 - 0.02 - 2 / 30 ) ) < 1e-9 );

} );

test( 'remembers when each utterance started, for audio sync', () => {

	const timeline = new FrameTimeline();
	timeline.reset( 1, 30 );
	timeline.push( 0, 1.0, null, [ 0 ], 1 );
	timeline.push( 1, 1.1, 'u1', [ 0 ], 1.1 );
	timeline.push( 2, 1.2, 'u1', [ 0 ], 1.2 );
	assert.equal( timeline.utteranceStarts.get( 'u1' ), 1.1 );
	assert.equal( timeline.sample( 1.2 + 2 / 30 ).utterance, 'u1' );

} );

test( 'played-out frames are released, so overflow only counts frames never shown', () => {

	const timeline = new FrameTimeline( { capacity: 8, delayFrames: 0 } );
	timeline.reset( 1, 30 );
	for ( let seq = 0; seq < 40; seq ++ ) {

		timeline.push( seq, seq / 30, null, [ 0 ], seq / 30 );
		timeline.sample( seq / 30 );

	}

	assert.equal( timeline.droppedOverflow, 0 );
	assert.ok( timeline.frames.length <= 2 );

} );

test( 'a clock step back starts the buffer over instead of interpolating across it', () => {

	const timeline = new FrameTimeline( { delayFrames: 0 } );
	timeline.reset( 1, 30 );
	timeline.push( 0, 100.0, null, [ 0.0 ], 10.0 );
	timeline.push( 1, 100.1, null, [ 0.5 ], 10.1 );
	timeline.push( 2, 50.0, null, [ 1.0 ], 10.2 );
	assert.equal( timeline.frames.length, 1 );
	assert.ok( Math.abs( timeline.sample( 10.2 ).weights[ 0 ] - 1.0 ) < 1e-6 );

} );
